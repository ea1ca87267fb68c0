//! `loco-bridge`'s configuration file (TOML) and the locomotive's key file.
//!
//! The configuration names the locomotive, the address it listens on, its key file, the Arduino's
//! serial port, the wheels (which turn encoder ticks into millimetres) and the ATO's limits;
//! `loco-bridge.example.toml` shows and explains every field. Parsing is strict — unknown fields are
//! refused, so a typo never silently leaves a limit at its default — and every error names the
//! file, the line and the field at fault.
//!
//! The key file holds the locomotive's 32-byte pre-shared key as 64 hex digits (whitespace around
//! them is ignored). Whoever holds it can drive the locomotive, so it is refused when the group or
//! others may read it, like ssh refuses a private key; [`write_new_key_file`] makes one with mode
//! 0600 from the operating system's entropy.

use std::fs::OpenOptions;
use std::io::Write;
use std::net::SocketAddr;
use std::ops::Range;
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

use serde::Deserialize;
use snow::resolvers::{CryptoResolver, DefaultResolver};
use toml::Spanned;
use zeroize::Zeroizing;

use crate::ato::AtoConfig;
use crate::protocol::LocoNumber;
use crate::secure::{PSK_LEN, Psk};

/// The Arduino's serial rate when the file does not say (the firmware's `Serial.begin`).
pub const DEFAULT_BAUD: u32 = 115_200;
/// The controller's silence after which the locomotive brakes to a stand, when the file does not
/// say (the 300 ms).
pub const DEFAULT_LINK_TIMEOUT_MS: u32 = 300;
/// The shortest link timeout accepted: below a few 10 ms control periods every scheduling hiccup
/// would stop the locomotive.
pub const MIN_LINK_TIMEOUT_MS: u32 = 50;
/// Permission bits of the group and others; none may be set on a key file.
const GROUP_OTHER_BITS: u32 = 0o077;
/// The mode a new key file gets: read and write for its owner only.
const KEY_FILE_MODE: u32 = 0o600;

/// The validated configuration of one locomotive's bridge.
#[derive(Clone, Debug, PartialEq)]
pub struct BridgeConfig {
    pub loco: LocoNumber,
    /// Where the bridge accepts sessions (controller and tools).
    pub listen: SocketAddr,
    /// The pre-shared key's file, resolved against the configuration file's folder.
    pub key_file: PathBuf,
    pub arduino: ArduinoConfig,
    pub wheels: WheelConfig,
    pub limits: LimitsConfig,
    /// Time constant of the motor's response to a demanded acceleration (`[motor] lag_s`), s.
    pub motor_lag_s: f64,
}

/// The `[arduino]` section: the motor and encoder board's serial port.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ArduinoConfig {
    /// The device, best a stable `/dev/serial/by-id/…` name.
    pub port: PathBuf,
    pub baud: u32,
}

/// The `[wheels]` section: what one encoder tick is along the track.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WheelConfig {
    pub diameter_mm: f64,
    /// Encoder ticks per wheel revolution (after the gearing, if the encoder sits on the motor).
    pub ticks_per_rev: u32,
}

impl WheelConfig {
    /// Track length per encoder tick: the wheel's circumference over the ticks of one turn.
    pub fn mm_per_tick(&self) -> f64 {
        std::f64::consts::PI * self.diameter_mm / f64::from(self.ticks_per_rev)
    }
}

/// The `[limits]` section: what the ATO may do and when it must stop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LimitsConfig {
    pub max_speed_mm_per_s: f64,
    pub max_accel_mm_per_s2: f64,
    /// The braking curves' deceleration (to a stopping point, the EoA, an obstacle, a silent link).
    pub service_decel_mm_per_s2: f64,
    /// The deceleration an emergency stop is assumed to reach; at least the service deceleration.
    pub emergency_decel_mm_per_s2: f64,
    /// Distance kept short of the end of authority, mm.
    pub eoa_margin_mm: f64,
    /// Distance kept short of a standing vehicle that is not coupled to, mm.
    pub obstacle_margin_mm: f64,
    /// Controller silence after which the locomotive brakes to a stand, ms.
    pub link_timeout_ms: u32,
    /// Largest accepted difference between the controller's position and dead reckoning, mm.
    pub position_limit_mm: f64,
    /// Above the supervised speed by more than this: emergency brake (overspeed), mm/s.
    pub overspeed_tolerance_mm_per_s: f64,
    /// No encoder reading for this long: the Arduino is silent, emergency brake, ms.
    pub arduino_timeout_ms: u32,
}

impl BridgeConfig {
    /// Parses `text`, the contents of the file `file`; the key file resolves against `base_dir`.
    pub fn parse(file: &str, text: &str, base_dir: &Path) -> Result<BridgeConfig, ConfigError> {
        let source = Source { file, text };
        let raw: RawFile = toml::from_str(text).map_err(|e| {
            source.error(
                &e.span().unwrap_or(0..0),
                ConfigProblem::Syntax(e.message().trim().to_owned()),
            )
        })?;
        let bridge = raw.bridge;
        let listen = bridge.listen.get_ref().parse::<SocketAddr>().map_err(|e| {
            source.error(
                &bridge.listen.span(),
                ConfigProblem::BadAddress {
                    value: bridge.listen.get_ref().clone(),
                    reason: e.to_string(),
                },
            )
        })?;
        let key_file = source.non_empty("bridge", "key_file", &bridge.key_file)?;
        let port = source.non_empty("arduino", "port", &raw.arduino.port)?;
        let baud = source.positive_int("arduino", "baud", &raw.arduino.baud)?;
        let wheels = WheelConfig {
            diameter_mm: source.positive("wheels", "diameter_mm", &raw.wheels.diameter_mm)?,
            ticks_per_rev: source.positive_int(
                "wheels",
                "ticks_per_rev",
                &raw.wheels.ticks_per_rev,
            )?,
        };
        let limits = source.limits(&raw.limits)?;
        let motor_lag_s = source.positive("motor", "lag_s", &raw.motor.lag_s)?;
        Ok(BridgeConfig {
            loco: bridge.loco,
            listen,
            key_file: base_dir.join(key_file),
            arduino: ArduinoConfig {
                port: PathBuf::from(port),
                baud,
            },
            wheels,
            limits,
            motor_lag_s,
        })
    }

    /// Reads and parses the configuration file at `path`.
    pub fn load(path: &Path) -> Result<BridgeConfig, LoadError> {
        let text = std::fs::read_to_string(path).map_err(|source| LoadError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let base_dir = path
            .parent()
            .map_or_else(|| PathBuf::from("."), Path::to_path_buf);
        Ok(Self::parse(&path.display().to_string(), &text, &base_dir)?)
    }

    /// The ATO controller's configuration: these limits, wheels and motor.
    pub fn ato_config(&self) -> AtoConfig {
        let l = &self.limits;
        AtoConfig {
            service_decel_mm_per_s2: l.service_decel_mm_per_s2,
            emergency_decel_mm_per_s2: l.emergency_decel_mm_per_s2,
            max_accel_mm_per_s2: l.max_accel_mm_per_s2,
            max_speed_mm_per_s: l.max_speed_mm_per_s,
            eoa_margin_mm: l.eoa_margin_mm,
            obstacle_margin_mm: l.obstacle_margin_mm,
            overspeed_tolerance_mm_per_s: l.overspeed_tolerance_mm_per_s,
            link_timeout_ms: l.link_timeout_ms,
            position_disagreement_limit_mm: l.position_limit_mm,
            arduino_timeout_ms: l.arduino_timeout_ms,
            wheel_diameter_mm: self.wheels.diameter_mm,
            encoder_ticks_per_rev: self.wheels.ticks_per_rev,
            motor_lag_s: self.motor_lag_s,
        }
    }
}

/// A configuration that could not be read or parsed.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("cannot read {}: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Config(#[from] ConfigError),
}

/// A problem in the configuration file, at a line.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{file}:{line}: {problem}")]
pub struct ConfigError {
    /// The file as the user named it.
    pub file: String,
    /// 1-based line of the value (or table) at fault.
    pub line: usize,
    pub problem: ConfigProblem,
}

/// What is wrong with the configuration.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ConfigProblem {
    /// Not TOML, an unknown or missing field, or a value of the wrong type (toml's message).
    #[error("{0}")]
    Syntax(String),
    #[error(
        "[bridge] listen = \"{value}\": not an address and port like \"0.0.0.0:7401\" ({reason})"
    )]
    BadAddress { value: String, reason: String },
    #[error("[{section}] {field} is empty")]
    Empty {
        section: &'static str,
        field: &'static str,
    },
    #[error("[{section}] {field} = {value}: {expected}")]
    BadValue {
        section: &'static str,
        field: &'static str,
        value: String,
        expected: &'static str,
    },
}

/// A key file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum KeyFileError {
    #[error("cannot read the key file {}: {source} (make one with `loco-bridge keygen FILE`)", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(
        "the key file {} may be read by others (mode {mode:04o}); `chmod 600 {}`",
        path.display(),
        path.display()
    )]
    Exposed { path: PathBuf, mode: u32 },
    #[error("the key file {} does not hold a key: {reason}", path.display())]
    Malformed { path: PathBuf, reason: String },
    #[error("cannot write the key file {}: {source}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("no entropy for a new key: {0}")]
    Entropy(String),
}

/// Reads the pre-shared key in `path`: 64 hex digits, readable by its owner only.
pub fn read_key_file(path: &Path) -> Result<Psk, KeyFileError> {
    let read_error = |source| KeyFileError::Read {
        path: path.to_path_buf(),
        source,
    };
    let mode = std::fs::metadata(path)
        .map_err(read_error)?
        .permissions()
        .mode();
    if mode & GROUP_OTHER_BITS != 0 {
        return Err(KeyFileError::Exposed {
            path: path.to_path_buf(),
            mode: mode & 0o7777,
        });
    }
    let text = Zeroizing::new(std::fs::read_to_string(path).map_err(read_error)?);
    Psk::from_hex(&text).map_err(|e| KeyFileError::Malformed {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

/// A fresh key from the operating system's entropy (snow's resolver, `getrandom`).
pub fn new_key() -> Result<Psk, KeyFileError> {
    let mut rng = DefaultResolver
        .resolve_rng()
        .ok_or_else(|| KeyFileError::Entropy("snow was built without an RNG".to_owned()))?;
    let mut bytes = Zeroizing::new([0u8; PSK_LEN]);
    rng.try_fill_bytes(bytes.as_mut_slice())
        .map_err(|e| KeyFileError::Entropy(e.to_string()))?;
    Ok(Psk::from_bytes(*bytes))
}

/// Writes a fresh key to `path` with mode 0600; an existing file is never overwritten.
pub fn write_new_key_file(path: &Path) -> Result<Psk, KeyFileError> {
    let key = new_key()?;
    let write_error = |source| KeyFileError::Write {
        path: path.to_path_buf(),
        source,
    };
    let mut file = OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(KEY_FILE_MODE)
        .open(path)
        .map_err(write_error)?;
    writeln!(file, "{}", key.to_hex().as_str()).map_err(write_error)?;
    file.sync_all().map_err(write_error)?;
    Ok(key)
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    bridge: RawBridge,
    arduino: RawArduino,
    wheels: RawWheels,
    limits: RawLimits,
    #[serde(default)]
    motor: RawMotor,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMotor {
    #[serde(default = "default_motor_lag_s")]
    lag_s: Spanned<f64>,
}

impl Default for RawMotor {
    fn default() -> Self {
        Self {
            lag_s: default_motor_lag_s(),
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBridge {
    loco: LocoNumber,
    listen: Spanned<String>,
    key_file: Spanned<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawArduino {
    port: Spanned<String>,
    #[serde(default = "default_baud")]
    baud: Spanned<u32>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawWheels {
    diameter_mm: Spanned<f64>,
    ticks_per_rev: Spanned<u32>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLimits {
    max_speed_mm_per_s: Spanned<f64>,
    max_accel_mm_per_s2: Spanned<f64>,
    service_decel_mm_per_s2: Spanned<f64>,
    emergency_decel_mm_per_s2: Spanned<f64>,
    eoa_margin_mm: Spanned<f64>,
    obstacle_margin_mm: Spanned<f64>,
    #[serde(default = "default_link_timeout_ms")]
    link_timeout_ms: Spanned<u32>,
    position_limit_mm: Spanned<f64>,
    #[serde(default = "default_overspeed_tolerance")]
    overspeed_tolerance_mm_per_s: Spanned<f64>,
    #[serde(default = "default_arduino_timeout_ms")]
    arduino_timeout_ms: Spanned<u32>,
}

fn default_baud() -> Spanned<u32> {
    Spanned::new(0..0, DEFAULT_BAUD)
}

fn default_link_timeout_ms() -> Spanned<u32> {
    Spanned::new(0..0, DEFAULT_LINK_TIMEOUT_MS)
}

fn default_overspeed_tolerance() -> Spanned<f64> {
    Spanned::new(0..0, AtoConfig::default().overspeed_tolerance_mm_per_s)
}

fn default_arduino_timeout_ms() -> Spanned<u32> {
    Spanned::new(0..0, AtoConfig::default().arduino_timeout_ms)
}

fn default_motor_lag_s() -> Spanned<f64> {
    Spanned::new(0..0, AtoConfig::default().motor_lag_s)
}

/// The file being parsed: turns spans into lines.
struct Source<'a> {
    file: &'a str,
    text: &'a str,
}

impl Source<'_> {
    /// The 1-based line holding byte `offset`.
    fn line_of(&self, offset: usize) -> usize {
        let end = offset.min(self.text.len());
        1 + self.text.bytes().take(end).filter(|&b| b == b'\n').count()
    }

    fn error(&self, span: &Range<usize>, problem: ConfigProblem) -> ConfigError {
        ConfigError {
            file: self.file.to_owned(),
            line: self.line_of(span.start),
            problem,
        }
    }

    fn bad_value(
        &self,
        section: &'static str,
        field: &'static str,
        value: &Spanned<impl ToString>,
        expected: &'static str,
    ) -> ConfigError {
        self.error(
            &value.span(),
            ConfigProblem::BadValue {
                section,
                field,
                value: value.get_ref().to_string(),
                expected,
            },
        )
    }

    fn non_empty<'v>(
        &self,
        section: &'static str,
        field: &'static str,
        value: &'v Spanned<String>,
    ) -> Result<&'v str, ConfigError> {
        let text = value.get_ref().trim();
        if text.is_empty() {
            Err(self.error(&value.span(), ConfigProblem::Empty { section, field }))
        } else {
            Ok(text)
        }
    }

    fn positive(
        &self,
        section: &'static str,
        field: &'static str,
        value: &Spanned<f64>,
    ) -> Result<f64, ConfigError> {
        let v = *value.get_ref();
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.bad_value(section, field, value, "must be positive and finite"))
        }
    }

    fn non_negative(
        &self,
        section: &'static str,
        field: &'static str,
        value: &Spanned<f64>,
    ) -> Result<f64, ConfigError> {
        let v = *value.get_ref();
        if v.is_finite() && v >= 0.0 {
            Ok(v)
        } else {
            Err(self.bad_value(section, field, value, "must be zero or more and finite"))
        }
    }

    fn positive_int(
        &self,
        section: &'static str,
        field: &'static str,
        value: &Spanned<u32>,
    ) -> Result<u32, ConfigError> {
        match *value.get_ref() {
            0 => Err(self.bad_value(section, field, value, "must be at least 1")),
            v => Ok(v),
        }
    }

    fn limits(&self, raw: &RawLimits) -> Result<LimitsConfig, ConfigError> {
        const S: &str = "limits";
        let service_decel_mm_per_s2 =
            self.positive(S, "service_decel_mm_per_s2", &raw.service_decel_mm_per_s2)?;
        let emergency_decel_mm_per_s2 = self.positive(
            S,
            "emergency_decel_mm_per_s2",
            &raw.emergency_decel_mm_per_s2,
        )?;
        if emergency_decel_mm_per_s2 < service_decel_mm_per_s2 {
            return Err(self.bad_value(
                S,
                "emergency_decel_mm_per_s2",
                &raw.emergency_decel_mm_per_s2,
                "must be at least service_decel_mm_per_s2",
            ));
        }
        let link_timeout_ms = *raw.link_timeout_ms.get_ref();
        if link_timeout_ms < MIN_LINK_TIMEOUT_MS {
            return Err(self.bad_value(
                S,
                "link_timeout_ms",
                &raw.link_timeout_ms,
                "must be at least 50 ms (5 control periods)",
            ));
        }
        Ok(LimitsConfig {
            max_speed_mm_per_s: self.positive(S, "max_speed_mm_per_s", &raw.max_speed_mm_per_s)?,
            max_accel_mm_per_s2: self.positive(
                S,
                "max_accel_mm_per_s2",
                &raw.max_accel_mm_per_s2,
            )?,
            service_decel_mm_per_s2,
            emergency_decel_mm_per_s2,
            eoa_margin_mm: self.non_negative(S, "eoa_margin_mm", &raw.eoa_margin_mm)?,
            obstacle_margin_mm: self.non_negative(
                S,
                "obstacle_margin_mm",
                &raw.obstacle_margin_mm,
            )?,
            link_timeout_ms,
            position_limit_mm: self.positive(S, "position_limit_mm", &raw.position_limit_mm)?,
            overspeed_tolerance_mm_per_s: self.non_negative(
                S,
                "overspeed_tolerance_mm_per_s",
                &raw.overspeed_tolerance_mm_per_s,
            )?,
            arduino_timeout_ms: self.positive_int(
                S,
                "arduino_timeout_ms",
                &raw.arduino_timeout_ms,
            )?,
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests fail loudly")]
mod tests {
    use super::*;

    const EXAMPLE: &str = include_str!("../loco-bridge.example.toml");

    fn parse(text: &str) -> Result<BridgeConfig, ConfigError> {
        BridgeConfig::parse("loco-bridge.toml", text, Path::new("/etc/loco-bridge"))
    }

    /// The error message after replacing `from` by `to` in the example.
    fn error_with(from: &str, to: &str) -> String {
        assert!(EXAMPLE.contains(from), "{from}");
        parse(&EXAMPLE.replacen(from, to, 1))
            .unwrap_err()
            .to_string()
    }

    /// The example's 1-based line that starts with `prefix`.
    fn line_of(prefix: &str) -> usize {
        1 + EXAMPLE.lines().position(|l| l.starts_with(prefix)).unwrap()
    }

    #[test]
    fn the_example_parses() {
        let c = parse(EXAMPLE).unwrap();
        assert_eq!(c.loco, 1);
        assert_eq!(c.listen, "0.0.0.0:7401".parse::<SocketAddr>().unwrap());
        assert_eq!(c.key_file, Path::new("/etc/loco-bridge/loco-1.key"));
        assert_eq!(c.arduino.port, Path::new("/dev/ttyACM0"));
        assert_eq!(c.arduino.baud, 115_200);
        assert_eq!(c.wheels.ticks_per_rev, 64);
        // π × 32 mm / 64 ticks = π/2 mm.
        assert!((c.wheels.mm_per_tick() - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!(c.limits.link_timeout_ms, 300);
        assert_eq!(c.limits.service_decel_mm_per_s2, 180.0);
        assert_eq!(c.limits.emergency_decel_mm_per_s2, 225.0);
        assert_eq!(c.limits.position_limit_mm, 60.0);
        assert_eq!(c.motor_lag_s, 0.15);
        let ato = c.ato_config();
        assert_eq!(ato.check(), Ok(()));
        assert_eq!(ato.link_timeout_ms, 300);
        assert_eq!(ato.position_disagreement_limit_mm, 60.0);
        assert_eq!(ato.mm_per_tick(), c.wheels.mm_per_tick());
    }

    #[test]
    fn optional_fields_take_their_defaults() {
        let text: String = EXAMPLE
            .lines()
            .filter(|l| {
                ![
                    "baud",
                    "link_timeout_ms",
                    "overspeed_tolerance_mm_per_s",
                    "arduino_timeout_ms",
                    "[motor]",
                    "lag_s",
                ]
                .iter()
                .any(|optional| l.starts_with(optional))
            })
            .map(|l| format!("{l}\n"))
            .collect();
        let c = parse(&text).unwrap();
        assert_eq!(c.arduino.baud, DEFAULT_BAUD);
        assert_eq!(c.limits.link_timeout_ms, DEFAULT_LINK_TIMEOUT_MS);
        let defaults = AtoConfig::default();
        assert_eq!(c.motor_lag_s, defaults.motor_lag_s);
        assert_eq!(c.limits.arduino_timeout_ms, defaults.arduino_timeout_ms);
        assert_eq!(
            c.limits.overspeed_tolerance_mm_per_s,
            defaults.overspeed_tolerance_mm_per_s
        );
    }

    #[test]
    fn each_bad_field_names_its_line_and_the_problem() {
        let cases = [
            (
                "listen = \"0.0.0.0:7401\"",
                "listen = \"0.0.0.0\"",
                "listen",
                "[bridge] listen = \"0.0.0.0\": not an address and port like \"0.0.0.0:7401\"",
            ),
            (
                "key_file = \"loco-1.key\"",
                "key_file = \"  \"",
                "key_file",
                "[bridge] key_file is empty",
            ),
            (
                "port = \"/dev/ttyACM0\"",
                "port = \"\"",
                "port",
                "[arduino] port is empty",
            ),
            (
                "baud = 115200",
                "baud = 0",
                "baud",
                "[arduino] baud = 0: must be at least 1",
            ),
            (
                "diameter_mm = 32.0",
                "diameter_mm = -32.0",
                "diameter_mm",
                "[wheels] diameter_mm = -32: must be positive and finite",
            ),
            (
                "ticks_per_rev = 64",
                "ticks_per_rev = 0",
                "ticks_per_rev",
                "[wheels] ticks_per_rev = 0: must be at least 1",
            ),
            (
                "max_speed_mm_per_s = 350.0",
                "max_speed_mm_per_s = nan",
                "max_speed_mm_per_s",
                "[limits] max_speed_mm_per_s = NaN: must be positive and finite",
            ),
            (
                "max_accel_mm_per_s2 = 120.0",
                "max_accel_mm_per_s2 = 0.0",
                "max_accel_mm_per_s2",
                "[limits] max_accel_mm_per_s2 = 0: must be positive and finite",
            ),
            (
                "service_decel_mm_per_s2 = 180.0",
                "service_decel_mm_per_s2 = inf",
                "service_decel_mm_per_s2",
                "[limits] service_decel_mm_per_s2 = inf: must be positive and finite",
            ),
            (
                "emergency_decel_mm_per_s2 = 225.0",
                "emergency_decel_mm_per_s2 = 150.0",
                "emergency_decel_mm_per_s2",
                "[limits] emergency_decel_mm_per_s2 = 150: must be at least service_decel_mm_per_s2",
            ),
            (
                "eoa_margin_mm = 20.0",
                "eoa_margin_mm = -1.0",
                "eoa_margin_mm",
                "[limits] eoa_margin_mm = -1: must be zero or more and finite",
            ),
            (
                "obstacle_margin_mm = 40.0",
                "obstacle_margin_mm = -0.5",
                "obstacle_margin_mm",
                "[limits] obstacle_margin_mm = -0.5: must be zero or more and finite",
            ),
            (
                "link_timeout_ms = 300",
                "link_timeout_ms = 10",
                "link_timeout_ms",
                "[limits] link_timeout_ms = 10: must be at least 50 ms",
            ),
            (
                "position_limit_mm = 60.0",
                "position_limit_mm = 0.0",
                "position_limit_mm",
                "[limits] position_limit_mm = 0: must be positive and finite",
            ),
            (
                "overspeed_tolerance_mm_per_s = 20.0",
                "overspeed_tolerance_mm_per_s = -20.0",
                "overspeed_tolerance_mm_per_s",
                "[limits] overspeed_tolerance_mm_per_s = -20: must be zero or more",
            ),
            (
                "arduino_timeout_ms = 100",
                "arduino_timeout_ms = 0",
                "arduino_timeout_ms",
                "[limits] arduino_timeout_ms = 0: must be at least 1",
            ),
            (
                "lag_s = 0.15",
                "lag_s = 0.0",
                "lag_s",
                "[motor] lag_s = 0: must be positive and finite",
            ),
        ];
        for (from, to, field, expected) in cases {
            let e = error_with(from, to);
            let at = format!("loco-bridge.toml:{}: ", line_of(field));
            assert!(e.starts_with(&at), "{field}: {e}");
            assert!(e.contains(expected), "{field}: {e}");
        }
    }

    #[test]
    fn unknown_missing_and_mistyped_fields_are_refused() {
        let e = error_with("eoa_margin_mm", "eoa_margn_mm");
        assert!(e.contains("unknown field `eoa_margn_mm`"), "{e}");
        assert!(
            e.starts_with(&format!("loco-bridge.toml:{}:", line_of("eoa_margin_mm"))),
            "{e}"
        );
        let e = error_with("position_limit_mm = 60.0", "");
        assert!(e.contains("missing field `position_limit_mm`"), "{e}");
        let e = error_with("loco = 1", "loco = \"one\"");
        assert!(
            e.starts_with(&format!("loco-bridge.toml:{}:", line_of("loco"))),
            "{e}"
        );
        let e = error_with("loco = 1", "loco = 70000");
        assert!(
            e.starts_with(&format!("loco-bridge.toml:{}:", line_of("loco"))),
            "{e}"
        );
        let e = error_with("[wheels]", "[wheel]");
        assert!(e.contains("unknown field `wheel`"), "{e}");
    }

    /// A fresh folder for one test's files.
    fn scratch_dir(test: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!(
            "firmware-bridge-config-{}-{test}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn keygen_writes_a_private_key_that_reads_back() {
        let dir = scratch_dir("keygen");
        let path = dir.join("loco-1.key");
        let written = write_new_key_file(&path).unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600);
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.trim().len(), 64);
        assert!(text.trim().chars().all(|c| c.is_ascii_hexdigit()));
        assert_eq!(read_key_file(&path).unwrap(), written);

        // An existing key is never overwritten.
        let e = write_new_key_file(&path).unwrap_err().to_string();
        assert!(e.contains("cannot write the key file"), "{e}");
        assert_eq!(read_key_file(&path).unwrap(), written);

        // Two keys differ (the chance of a 256-bit collision is nil).
        let other = write_new_key_file(&dir.join("loco-2.key")).unwrap();
        assert_ne!(other, written);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn unusable_key_files_are_refused_with_the_reason() {
        let dir = scratch_dir("bad-keys");
        let missing = dir.join("missing.key");
        let e = read_key_file(&missing).unwrap_err().to_string();
        assert!(e.contains("cannot read the key file"), "{e}");
        assert!(e.contains("missing.key"), "{e}");

        let exposed = dir.join("exposed.key");
        write_new_key_file(&exposed).unwrap();
        std::fs::set_permissions(&exposed, std::fs::Permissions::from_mode(0o644)).unwrap();
        let e = read_key_file(&exposed).unwrap_err().to_string();
        assert!(e.contains("may be read by others (mode 0644)"), "{e}");
        assert!(e.contains("chmod 600"), "{e}");

        let write_private = |name: &str, text: &str| {
            let path = dir.join(name);
            let mut f = OpenOptions::new()
                .write(true)
                .create_new(true)
                .mode(0o600)
                .open(&path)
                .unwrap();
            f.write_all(text.as_bytes()).unwrap();
            path
        };
        let short = write_private("short.key", "abcd\n");
        let e = read_key_file(&short).unwrap_err().to_string();
        assert!(
            e.contains("a pre-shared key is 64 hex digits, this one has 4"),
            "{e}"
        );

        let not_hex = write_private("not-hex.key", &"zz".repeat(32));
        let e = read_key_file(&not_hex).unwrap_err().to_string();
        assert!(e.contains("not-hex.key does not hold a key"), "{e}");
        assert!(e.contains("character 0 is 'z'"), "{e}");

        let good = write_private("good.key", &format!("  {}\n\n", "0f".repeat(32)));
        assert_eq!(
            read_key_file(&good).unwrap().to_hex().as_str(),
            "0f".repeat(32)
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
