//! The simulated Arduino: the locomotive's motor and encoder board, between the bridge's line
//! protocol and the one locomotive plant.
//!
//! It speaks the Arduino's side of [`firmware_bridge::arduino`]: it parses the Pi's motor commands
//! and keeps the last one, as the board's motor driver does, and reports the encoder as `T` lines
//! with its own microsecond clock (the virtual clock here). Like the firmware, it brakes by itself
//! when no command has come for [`ARDUINO_COMMAND_TIMEOUT_MS`] (its watchdog). The yard applies the
//! command to the plant; the plant is the only dynamics model.

use firmware_bridge::arduino::{
    ARDUINO_COMMAND_TIMEOUT_MS, EncoderReading, FromArduino, MotorCommand, MotorCommandDecoder,
    encode_line,
};

/// The watchdog's timeout, ns.
const COMMAND_TIMEOUT_NS: i64 = ARDUINO_COMMAND_TIMEOUT_MS as i64 * 1_000_000;

/// What the plant is asked to do, as the board's motor driver does it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SimMotor {
    /// Demand this acceleration (negative brakes).
    Accelerate { mm_per_s2: f64 },
    /// Brake and hold at a stand.
    Hold,
}

/// The simulated board.
#[derive(Debug)]
pub struct SimArduino {
    decoder: MotorCommandDecoder,
    command: MotorCommand,
    /// When the last complete command came; `None` before the first.
    last_command_ns: Option<i64>,
}

impl Default for SimArduino {
    fn default() -> Self {
        Self {
            decoder: MotorCommandDecoder::default(),
            // The board powers up with the brake on.
            command: MotorCommand::Hold,
            last_command_ns: None,
        }
    }
}

impl SimArduino {
    /// Takes bytes from the Pi at `now_ns`; the last complete command wins.
    pub fn receive(&mut self, now_ns: i64, bytes: &[u8]) {
        self.decoder.push(bytes);
        while let Some(command) = self.decoder.next_message() {
            self.command = command;
            self.last_command_ns = Some(now_ns);
        }
    }

    /// The encoder reading at `now_ns`, as the line the board sends.
    pub fn encoder_line(&self, ticks: u64, now_ns: i64) -> Vec<u8> {
        let t_us = u64::try_from(now_ns / 1_000).unwrap_or(0);
        encode_line(&FromArduino::Encoder(EncoderReading { ticks, t_us }))
    }

    /// What the motor driver does at `now_ns`, until the next command: the last command, or the
    /// watchdog's brake once the commands have stopped for [`ARDUINO_COMMAND_TIMEOUT_MS`].
    pub fn command(&self, now_ns: i64) -> SimMotor {
        let silent = self
            .last_command_ns
            .is_some_and(|t| now_ns.saturating_sub(t) > COMMAND_TIMEOUT_NS);
        let command = if silent {
            MotorCommand::EmergencyBrake
        } else {
            self.command
        };
        match command {
            MotorCommand::Accelerate { mm_per_s2 } => SimMotor::Accelerate { mm_per_s2 },
            MotorCommand::Hold => SimMotor::Hold,
            // The plant clamps the demand to its brake limit (1.25 × the service deceleration).
            MotorCommand::EmergencyBrake => SimMotor::Accelerate {
                mm_per_s2: f64::NEG_INFINITY,
            },
        }
    }

    /// Lines from the Pi that did not parse.
    pub fn bad_lines(&self) -> u64 {
        self.decoder.counters().bad_lines
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    #[test]
    fn the_last_command_holds_until_the_watchdog_brakes() {
        let mut board = SimArduino::default();
        assert_eq!(board.command(0), SimMotor::Hold);
        board.receive(10 * MS, b"M 500\n");
        let driving = SimMotor::Accelerate { mm_per_s2: 50.0 };
        assert_eq!(board.command(10 * MS), driving);
        assert_eq!(board.command(10 * MS + COMMAND_TIMEOUT_NS), driving);
        let braking = SimMotor::Accelerate {
            mm_per_s2: f64::NEG_INFINITY,
        };
        assert_eq!(board.command(10 * MS + COMMAND_TIMEOUT_NS + 1), braking);
        // A command again, and the board follows it again.
        board.receive(400 * MS, b"M 500\n");
        assert_eq!(board.command(401 * MS), driving);
    }

    #[test]
    fn a_partial_line_is_no_command_for_the_watchdog() {
        let mut board = SimArduino::default();
        board.receive(0, b"M 500\n");
        board.receive(200 * MS, b"M 5");
        assert!(matches!(
            board.command(260 * MS),
            SimMotor::Accelerate { mm_per_s2 } if mm_per_s2 == f64::NEG_INFINITY
        ));
    }
}
