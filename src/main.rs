//! The `yardmaster` binary: a thin shell over the library (see `yardmaster --help`).

mod cli;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    firmware_bridge::logging::init();
    match cli::run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(failure) => {
            eprintln!("error: {}", one_line(failure.error()));
            ExitCode::from(failure.exit_code())
        }
    }
}

/// The error and its causes in one line, each said once ([`yardmaster::error_line`]).
fn one_line(error: &anyhow::Error) -> String {
    yardmaster::error_line(error.as_ref())
}
