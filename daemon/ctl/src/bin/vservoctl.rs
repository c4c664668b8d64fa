//! `vservoctl`: the operator CLI (see docs/running.md). Prints the result on stdout and
//! exits 0, or prints one line on stderr and exits with the code of the failure.

use std::process::ExitCode;

use vservo_runtime::shell::error_chain;

fn main() -> ExitCode {
    match vservo_ctl::run(std::env::args_os()) {
        Ok(output) => {
            print!("{}", output.text);
            ExitCode::SUCCESS
        }
        Err(error) => {
            eprintln!("vservoctl: {}", error_chain(&error));
            ExitCode::from(error.exit_code())
        }
    }
}
