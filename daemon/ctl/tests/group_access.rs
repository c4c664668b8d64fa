//! Who may operate an installed vservo (docs/cell-pc.md, "Who may operate"), on the host,
//! as root (CI runs as root; elsewhere the test says so and returns): a service user and a
//! group, a member and a non-member; in a private mount namespace an `/etc/vservo/ipc.toml`
//! naming a private IPC root owned by the service user (0750, the group may enter), a fake
//! controller running as the service user, and `vservoctl status` installed as the package
//! installs it (set-user-ID service user, mode 4750, the group) run as the member — answered —
//! and as the non-member — refused by the kernel; a copy without set-user-ID, run as the
//! non-member, refuses with its own one-line error and exit 5.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use vservo_messages::{
    ControllerState, ControllerStatus, OperatorResponse, Services, Shutdown, open_node,
};

const SERVE_ENV: &str = "VSERVO_GROUP_TEST_SERVE";

/// Not a test of its own: the fake controller, when the test below starts this binary as the
/// service user with [`SERVE_ENV`] naming the namespace. Serves `status` for 60 s at most.
#[test]
fn serve_operator_requests_when_asked() {
    let Ok(namespace) = std::env::var(SERVE_ENV) else {
        return;
    };
    let (node, _) = open_node("group-test-controller").expect("node");
    let services = Services::new(&node, &namespace);
    let server = services.operator().unwrap().server().unwrap();
    let shutdown = Shutdown::install().unwrap();
    let start = Instant::now();
    while !shutdown.requested() && start.elapsed() < Duration::from_secs(60) {
        server
            .answer_pending(|_| OperatorResponse {
                accepted: 1,
                status: ControllerStatus {
                    state: ControllerState::Idle as u32,
                    ..ControllerStatus::default()
                },
                ..OperatorResponse::default()
            })
            .unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn run(program: &str, args: &[&str]) -> std::process::Output {
    Command::new(program)
        .args(args)
        .output()
        .unwrap_or_else(|error| panic!("{program}: {error}"))
}

fn checked(program: &str, args: &[&str]) {
    let output = run(program, args);
    assert!(
        output.status.success(),
        "{program} {args:?}: {}",
        String::from_utf8_lossy(&output.stderr)
    );
}

/// Removes the users, the group, the directory and the shared memory under the test's
/// iceoryx2 prefix (its global management segment outlives every node), also when the test
/// fails.
struct Cleanup {
    users: Vec<String>,
    group: String,
    directory: PathBuf,
    remove_etc_vservo: bool,
    shm_prefix: String,
}

impl Drop for Cleanup {
    fn drop(&mut self) {
        for user in &self.users {
            let _ = run("userdel", &[user]);
        }
        let _ = run("groupdel", &[&self.group]);
        let _ = std::fs::remove_dir_all(&self.directory);
        if self.remove_etc_vservo {
            let _ = std::fs::remove_dir("/etc/vservo");
        }
        for entry in std::fs::read_dir("/dev/shm")
            .into_iter()
            .flatten()
            .flatten()
        {
            if entry
                .file_name()
                .to_string_lossy()
                .starts_with(&self.shm_prefix)
            {
                let _ = std::fs::remove_file(entry.path());
            }
        }
    }
}

fn id_of(kind: &str, name: &str) -> String {
    let output = run("id", &[kind, name]);
    String::from_utf8_lossy(&output.stdout).trim().to_owned()
}

#[test]
fn vservoctl_works_for_the_group_and_refuses_everyone_else() {
    if std::env::var_os(SERVE_ENV).is_some() {
        return;
    }
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("skipped: needs root to create users (CI runs as root)");
        return;
    }
    let tag = format!("vsgt{}", std::process::id() % 100_000);
    let group = tag.clone();
    let service = format!("{tag}-svc");
    let member = format!("{tag}-op");
    let other = format!("{tag}-x");
    let directory = std::env::temp_dir().join(format!("vservo-group-test-{tag}"));
    let remove_etc_vservo = !Path::new("/etc/vservo").exists();
    let _cleanup = Cleanup {
        users: vec![service.clone(), member.clone(), other.clone()],
        group: group.clone(),
        directory: directory.clone(),
        remove_etc_vservo,
        shm_prefix: format!("{tag}_"),
    };
    checked("groupadd", &["--system", &group]);
    for (user, groups) in [
        (&service, vec!["--gid", group.as_str()]),
        (&member, vec!["--groups", group.as_str()]),
        (&other, vec![]),
    ] {
        let mut args = vec![
            "--system",
            "--no-create-home",
            "--shell",
            "/usr/sbin/nologin",
        ];
        args.extend(groups);
        args.push(user);
        checked("useradd", &args);
    }

    // The installed layout: binaries any user can reach, the IPC root 0750 service:group.
    let bin = directory.join("bin");
    let root = directory.join("iceoryx2");
    std::fs::create_dir_all(&bin).unwrap();
    std::fs::create_dir_all(&root).unwrap();
    checked(
        "chmod",
        &["0755", directory.to_str().unwrap(), bin.to_str().unwrap()],
    );
    checked(
        "chown",
        &[&format!("{service}:{group}"), root.to_str().unwrap()],
    );
    checked("chmod", &["0750", root.to_str().unwrap()]);
    let installed = bin.join("vservoctl");
    let plain = bin.join("vservoctl-plain");
    let server = bin.join("serve");
    std::fs::copy(env!("CARGO_BIN_EXE_vservoctl"), &installed).unwrap();
    std::fs::copy(env!("CARGO_BIN_EXE_vservoctl"), &plain).unwrap();
    std::fs::copy(std::env::current_exe().unwrap(), &server).unwrap();
    checked(
        "chown",
        &[&format!("{service}:{group}"), installed.to_str().unwrap()],
    );
    checked("chmod", &["4750", installed.to_str().unwrap()]);
    checked(
        "chmod",
        &["0755", plain.to_str().unwrap(), server.to_str().unwrap()],
    );
    if remove_etc_vservo {
        std::fs::create_dir_all("/etc/vservo").unwrap();
    }

    let namespace = format!("{tag}-ns");
    let as_user = |user: &str| {
        format!(
            "setpriv --reuid={} --regid={} --init-groups",
            id_of("-u", user),
            id_of("-g", user)
        )
    };
    // Everything in a private mount namespace: only these processes see the ipc.toml.
    let script = format!(
        r#"
set -u
mount -t tmpfs -o mode=0755 tmpfs /etc/vservo
printf 'root = "{root}/"\nprefix = "{tag}_"\n' > /etc/vservo/ipc.toml
{as_service} env {SERVE_ENV}={namespace} {server} --exact serve_operator_requests_when_asked --test-threads=1 >/dev/null 2>&1 &
serving=$!
for attempt in $(seq 200); do
    {as_member} {installed} --namespace {namespace} status >/dev/null 2>&1 && break
    sleep 0.1
done
# Each from a shell of the user: setpriv still holds root's capabilities when it execs, which
# would get past the kernel's permission check.
{as_member} sh -c '{installed} --namespace {namespace} status' > {dir}/member.out 2>&1; echo "member $?"
{as_other} sh -c '{installed} --namespace {namespace} status' > {dir}/other.out 2>&1; echo "other $?"
{as_other} sh -c '{plain} --namespace {namespace} status' > {dir}/other-plain.out 2>&1; echo "other-plain $?"
kill $serving; wait $serving
exit 0
"#,
        root = root.display(),
        as_service = as_user(&service),
        as_member = as_user(&member),
        as_other = as_user(&other),
        installed = installed.display(),
        plain = plain.display(),
        server = server.display(),
        dir = directory.display(),
    );
    let output = run(
        "unshare",
        &["--mount", "--propagation", "private", "sh", "-c", &script],
    );
    let report = String::from_utf8_lossy(&output.stdout).into_owned();
    let code = |who: &str| -> i32 {
        report
            .lines()
            .find_map(|line| line.strip_prefix(&format!("{who} ")))
            .and_then(|code| code.trim().parse().ok())
            .unwrap_or_else(|| {
                panic!(
                    "no result for {who}: {report} {}",
                    String::from_utf8_lossy(&output.stderr)
                )
            })
    };
    let text = |file: &str| std::fs::read_to_string(directory.join(file)).unwrap_or_default();
    println!(
        "member: {} | other: {} | other (no set-user-ID): {}",
        text("member.out").trim(),
        text("other.out").trim(),
        text("other-plain.out").trim()
    );

    assert_eq!(code("member"), 0, "member: {}", text("member.out"));
    assert!(
        text("member.out").contains("idle"),
        "{}",
        text("member.out")
    );
    // The kernel refuses the non-member: mode 4750, not in the group.
    assert_ne!(code("other"), 0, "other: {}", text("other.out"));
    assert!(
        text("other.out").contains("Permission denied"),
        "{}",
        text("other.out")
    );
    // A vservoctl without set-user-ID refuses a caller who may not enter the IPC root.
    assert_eq!(code("other-plain"), 5, "{}", text("other-plain.out"));
    let line = text("other-plain.out");
    assert_eq!(line.trim().lines().count(), 1, "{line}");
    assert!(
        line.starts_with("vservoctl: permission denied: only members of group `vservo`"),
        "{line}"
    );
}
