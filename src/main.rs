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

/// The error and its causes in one line, each said once: a cause that its error's message already
/// quotes (`cannot read FILE: {source}`) is not repeated after it.
fn one_line(error: &anyhow::Error) -> String {
    let mut line = error.to_string();
    for cause in error.chain().skip(1) {
        let text = cause.to_string();
        if !line.contains(&text) {
            line.push_str(": ");
            line.push_str(&text);
        }
    }
    line
}
