//! Test-only helpers shared by the crates' test suites, so that each is written once:
//!
//! - [`alloc`]: the counting global allocator of the zero-allocation tests
//!   ([`count_allocations!`] installs it with its self-test; [`counting`],
//!   [`counting_bytes`]);
//! - [`unique_name`]: a name (iceoryx2 namespace, bus, file) no other test process uses;
//! - [`ScratchDir`]: a fresh temporary directory removed with its contents when dropped;
//! - [`process`]: child processes a test starts — killed when the test ends however it ends
//!   ([`KillOnDrop`], [`Children`]), signalled ([`signal`]), waited for with a time-out
//!   ([`wait_for_exit`]).

pub mod alloc;
pub mod process;
mod scratch;

pub use alloc::{CountingAllocator, allocations, bytes_allocated, counting, counting_bytes};
pub use process::{Children, Exited, KillOnDrop, signal, wait_for_exit};
pub use scratch::ScratchDir;

/// `vservo-<suite>-test-<pid>-<test>`: a name no other test of another run (process) uses and,
/// with a distinct `test`, no other test of this one — for iceoryx2 namespaces, shared-memory
/// buses and temporary files. `suite` names the test suite (e.g. the crate: `messages`).
pub fn unique_name(suite: &str, test: &str) -> String {
    format!("vservo-{suite}-test-{}-{test}", std::process::id())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unique_names_carry_the_suite_the_pid_and_the_test() {
        let name = unique_name("messages", "streams");
        assert_eq!(
            name,
            format!("vservo-messages-test-{}-streams", std::process::id())
        );
        assert_ne!(name, unique_name("messages", "commands"));
    }
}
