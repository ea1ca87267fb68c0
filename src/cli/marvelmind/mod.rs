//! `yardmaster marvelmind …`: decode a capture, read a live port, fit the registration.

mod decode;
mod read;
mod register;

use clap::Subcommand;

use super::Failure;

#[derive(Debug, Subcommand)]
pub enum MarvelmindCommand {
    /// Decode a capture of raw bytes: one JSON object per frame, then the counts.
    Decode(decode::DecodeArgs),
    /// Print live fixes from a modem or hedge (never writes to it).
    Read(read::ReadArgs),
    /// Fit yard_from_marvelmind to point pairs and save it under calibration/.
    Register(register::RegisterArgs),
}

pub fn run(command: MarvelmindCommand) -> Result<(), Failure> {
    match command {
        MarvelmindCommand::Decode(args) => decode::run(args),
        MarvelmindCommand::Read(args) => read::run(args),
        MarvelmindCommand::Register(args) => register::run(args),
    }
}
