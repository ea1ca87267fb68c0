//! Named positions: `PLACE`, `TRACK` (its middle) or `TRACK@S_MM`.

use super::graph::{Direction, TrackGraph, TrackId, TrackPos};

/// A position on a named track, and the direction of the track's s there.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Located {
    pub pos: TrackPos,
    /// Which way along the edge the track's s increases.
    pub track_direction: Direction,
    pub track: TrackId,
    pub track_s_mm: f64,
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum LocationError {
    #[error("unknown place or track \"{name}\"")]
    Unknown { name: String },
    #[error("\"{text}\": the distance after @ must be a number of mm")]
    BadDistance { text: String },
    #[error("\"{text}\": {s_mm} mm lies outside track \"{track}\" (0 to {length_mm:.1} mm)")]
    OutsideTrack {
        text: String,
        track: String,
        s_mm: f64,
        length_mm: f64,
    },
}

impl TrackGraph {
    /// Resolves `PLACE`, `TRACK` or `TRACK@S_MM`.
    pub fn locate(&self, text: &str) -> Result<Located, LocationError> {
        let (name, s_mm) = match text.split_once('@') {
            Some((name, s)) => {
                let s_mm: f64 = s.trim().parse().map_err(|_| LocationError::BadDistance {
                    text: text.to_owned(),
                })?;
                if !s_mm.is_finite() {
                    return Err(LocationError::BadDistance {
                        text: text.to_owned(),
                    });
                }
                (name.trim(), Some(s_mm))
            }
            None => (text.trim(), None),
        };
        if s_mm.is_none()
            && let Some(place) = self.place_named(name)
        {
            return Ok(self.track_position(place.track, place.s_mm));
        }
        let track = self
            .track_named(name)
            .ok_or_else(|| LocationError::Unknown {
                name: name.to_owned(),
            })?;
        let length_mm = self.track(track).length_mm;
        let s_mm = s_mm.unwrap_or(length_mm / 2.0);
        if !(0.0..=length_mm).contains(&s_mm) {
            return Err(LocationError::OutsideTrack {
                text: text.to_owned(),
                track: name.to_owned(),
                s_mm,
                length_mm,
            });
        }
        Ok(self.track_position(track, s_mm))
    }

    /// The position `s_mm` along a track (clamped to it).
    pub fn track_position(&self, track: TrackId, s_mm: f64) -> Located {
        let t = self.track(track);
        let s_mm = s_mm.clamp(0.0, t.length_mm);
        let mut remaining = s_mm;
        for (i, d) in t.path.iter().enumerate() {
            let length = self.edge(d.edge).length_mm();
            if remaining <= length || i + 1 == t.path.len() {
                let along = remaining.min(length);
                let edge_s = match d.direction {
                    Direction::Increasing => along,
                    Direction::Decreasing => length - along,
                };
                return Located {
                    pos: TrackPos {
                        edge: d.edge,
                        s_mm: edge_s,
                    },
                    track_direction: d.direction,
                    track,
                    track_s_mm: s_mm,
                };
            }
            remaining -= length;
        }
        // Tracks are never empty (validated); keep a total function all the same.
        Located {
            pos: TrackPos {
                edge: t.path[0].edge,
                s_mm: 0.0,
            },
            track_direction: Direction::Increasing,
            track,
            track_s_mm: 0.0,
        }
    }
}
