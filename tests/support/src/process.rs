//! Child processes of a test: killed (SIGKILL) and reaped when the test ends, however it
//! ends, so that no orphan keeps a bus file, a port or a namespace; signalled; waited for
//! with a time-out that fails the test instead of hanging it.

use std::io::Read;
use std::ops::{Deref, DerefMut};
use std::process::{Child, ExitStatus};
use std::time::{Duration, Instant};

/// Sends `signal` (e.g. `libc::SIGTERM`) to `child`.
pub fn signal(child: &Child, signal: libc::c_int) {
    let pid = libc::pid_t::try_from(child.id()).expect("a pid fits pid_t");
    // SAFETY: kill(2) on a child this test started; no memory is involved.
    unsafe { libc::kill(pid, signal) };
}

/// How a child ended, with what it wrote to its piped standard output and error (empty
/// when not piped).
#[derive(Debug)]
pub struct Exited {
    pub status: ExitStatus,
    pub stdout: String,
    pub stderr: String,
}

/// Waits until `child` exits, at most `patience`: past it the child is killed and the test
/// panics. Then reads its piped standard output and error to the end.
pub fn wait_for_exit(child: &mut Child, patience: Duration) -> Exited {
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().expect("try_wait on a child") {
            break status;
        }
        if start.elapsed() > patience {
            let _ = child.kill();
            let _ = child.wait();
            panic!("process {} did not exit within {patience:?}", child.id());
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let mut stdout = String::new();
    if let Some(mut out) = child.stdout.take() {
        out.read_to_string(&mut stdout)
            .expect("read the child's stdout");
    }
    let mut stderr = String::new();
    if let Some(mut err) = child.stderr.take() {
        err.read_to_string(&mut stderr)
            .expect("read the child's stderr");
    }
    Exited {
        status,
        stdout,
        stderr,
    }
}

/// A child killed (SIGKILL) and reaped when dropped, unless it has ended before. Derefs to
/// the [`Child`].
#[derive(Debug)]
pub struct KillOnDrop(pub Child);

impl KillOnDrop {
    /// SIGTERM, then [`wait_for_exit`] within `patience`.
    pub fn terminate(&mut self, patience: Duration) -> Exited {
        signal(&self.0, libc::SIGTERM);
        wait_for_exit(&mut self.0, patience)
    }
}

impl Deref for KillOnDrop {
    type Target = Child;

    fn deref(&self) -> &Child {
        &self.0
    }
}

impl DerefMut for KillOnDrop {
    fn deref_mut(&mut self) -> &mut Child {
        &mut self.0
    }
}

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The named processes a test started, each killed when the test ends if it still runs.
#[derive(Debug, Default)]
pub struct Children(Vec<(&'static str, KillOnDrop)>);

impl Children {
    pub fn push(&mut self, name: &'static str, child: Child) {
        self.0.push((name, KillOnDrop(child)));
    }

    /// The child `name`.
    pub fn get_mut(&mut self, name: &str) -> &mut Child {
        let index = self.index(name);
        &mut self.0[index].1
    }

    /// SIGTERM to the child `name` and its exit (SIGKILL and panic after `patience`): the
    /// status and its standard output.
    pub fn terminate(&mut self, name: &str, patience: Duration) -> (ExitStatus, String) {
        let index = self.index(name);
        let (_, mut child) = self.0.remove(index);
        let exited = child.terminate(patience);
        (exited.status, exited.stdout)
    }

    /// SIGKILL to the child `name`, reaped.
    pub fn kill(&mut self, name: &str) {
        let index = self.index(name);
        let (_, mut child) = self.0.remove(index);
        child.kill().unwrap();
        child.wait().unwrap();
    }

    fn index(&self, name: &str) -> usize {
        self.0
            .iter()
            .position(|(n, _)| *n == name)
            .unwrap_or_else(|| panic!("no child {name}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{BufRead, BufReader};
    use std::process::{Command, Stdio};

    fn sleeper() -> Child {
        Command::new("sh")
            .args([
                "-c",
                "trap 'echo bye; exit 3' TERM; echo ready >&2; while :; do sleep 0.01; done",
            ])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    }

    fn alive(pid: u32) -> bool {
        std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|stat| {
            stat.rsplit_once(')')
                .and_then(|(_, rest)| rest.trim_start().chars().next())
                .is_some_and(|state| state != 'Z' && state != 'X')
        })
    }

    #[test]
    fn a_dropped_guard_kills_and_reaps_its_child() {
        let guard = KillOnDrop(sleeper());
        let pid = guard.id();
        assert!(alive(pid));
        drop(guard);
        assert!(!alive(pid));
    }

    #[test]
    fn terminate_returns_the_status_and_the_output() {
        let mut children = Children::default();
        children.push("sleeper", sleeper());
        // The trap is set once the first line is written.
        let stderr = children.get_mut("sleeper").stderr.take().unwrap();
        let mut ready = String::new();
        BufReader::new(stderr).read_line(&mut ready).unwrap();
        assert_eq!(ready, "ready\n");
        let (status, stdout) = children.terminate("sleeper", Duration::from_secs(10));
        assert_eq!(status.code(), Some(3));
        assert_eq!(stdout, "bye\n");
    }

    #[test]
    #[should_panic(expected = "did not exit within")]
    fn a_child_that_does_not_exit_fails_the_wait() {
        let mut child = Command::new("sleep").arg("10").spawn().unwrap();
        wait_for_exit(&mut child, Duration::from_millis(50));
    }
}
