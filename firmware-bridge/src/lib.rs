//! The locomotive's side of yardmaster: what runs on each locomotive's Raspberry Pi.
//!
//! The controller (yardmaster) gives the locomotive shunting orders — moves with their route, speed
//! profile, stopping point and obstacles — and a movement authority; the locomotive drives itself
//! ([`ato`]), never passes its end of authority, and brakes to a stand on its own when the link goes
//! silent, on an emergency stop, or when the controller's position disagrees with its own.
//!
//! Pure, sans-IO modules (time is an argument, nothing reads a clock or touches a device):
//! - [`protocol`]: the versioned messages of the link;
//! - [`framing`]: length-delimited frames on a byte stream;
//! - [`secure`]: the Noise session (pre-shared key per locomotive) that authenticates and encrypts
//!   every frame, with replay and tamper counters;
//! - [`ato`]: braking curves, speed supervision, the speed controller, dead reckoning, fail-safe;
//! - [`arduino`]: the line protocol to the motor and encoder Arduino.
//!
//! The bridge's core, [`node`], combines them. I/O: [`config`] (the bridge's TOML and key files),
//! [`serial`] (a serial port kept open by a thread, reopened with back-off; yardmaster's
//! Marvelmind reader uses it too), [`arduino_link`] (the Arduino's port, and the emergency brake
//! that ends every supervision), [`tcp`] (an endpoint over tokio TCP, a reconnecting client),
//! [`serve`] (the binary's loop: TCP listener, the Arduino link, 100 Hz tick), [`tool`] (a session
//! of an emergency-stop tool), [`logging`] (both binaries' `tracing` to stderr, `RUST_LOG`). The binary `loco-bridge` runs [`serve`].

pub mod arduino;
pub mod ato;
pub mod framing;
pub mod link;
pub mod node;
pub mod protocol;
pub mod secure;

pub mod arduino_link;
pub mod clock;
pub mod config;
pub mod logging;
pub mod serial;
pub mod serve;
pub mod tcp;
pub mod tool;
