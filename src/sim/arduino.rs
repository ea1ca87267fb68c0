//! The simulated Arduino: the locomotive's motor and encoder board, between the bridge's line
//! protocol and the one locomotive plant.
//!
//! It speaks the Arduino's side of [`firmware_bridge::arduino`]: it parses the Pi's motor commands
//! and keeps the last one, as the board's motor driver does, and reports the encoder as `T` lines
//! with its own microsecond clock (the virtual clock here). The yard applies the command to the
//! plant; the plant is the only dynamics model.

use firmware_bridge::arduino::{
    EncoderReading, FromArduino, MotorCommand, MotorCommandDecoder, encode_line,
};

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
}

impl Default for SimArduino {
    fn default() -> Self {
        Self {
            decoder: MotorCommandDecoder::default(),
            // The board powers up with the brake on.
            command: MotorCommand::Hold,
        }
    }
}

impl SimArduino {
    /// Takes bytes from the Pi; the last complete command wins.
    pub fn receive(&mut self, bytes: &[u8]) {
        self.decoder.push(bytes);
        while let Some(command) = self.decoder.next_message() {
            self.command = command;
        }
    }

    /// The encoder reading at `now_ns`, as the line the board sends.
    pub fn encoder_line(&self, ticks: u64, now_ns: i64) -> Vec<u8> {
        let t_us = u64::try_from(now_ns / 1_000).unwrap_or(0);
        encode_line(&FromArduino::Encoder(EncoderReading { ticks, t_us }))
    }

    /// What the motor driver does until the next command.
    pub fn command(&self) -> SimMotor {
        match self.command {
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
