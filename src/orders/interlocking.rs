//! Route locking between locomotives.
//!
//! Each locomotive holds [`LockUnit`]s: stretches of track and switches in a position. A unit is
//! refused when another locomotive holds
//! - an overlapping stretch of the same edge (they would share track),
//! - the same switch in another position, or
//! - track within a switch's fouling zone (the first [`FOULING_POINT_MM`] of the switch's other
//!   legs) — either way round: my switch's zone under their track, or my track in their switch's
//!   zone.
//!
//! A locomotive's units are of two kinds: what it stands on (kept until it moves off), and what its
//! current move has locked, each unit freed once the train's rear has passed the unit's
//! `clear_mm` ([`Interlocking::release_behind`]), so a following train can close up behind it.
//! The switches keep the position they were last locked in; [`SwitchState`] reports it.
//!
//! [`FOULING_POINT_MM`]: super::footprint::FOULING_POINT_MM

use std::collections::BTreeMap;

use super::footprint::{LockItem, LockUnit, Span};
use super::plan::PlannedMove;
use crate::measure::LocoId;
use crate::plan::{EdgeId, LegPosition, SwitchId, TrackGraph};

/// Where the switches are set, as the yard knows it; fusion reads switch positions through it.
pub trait SwitchState {
    /// The position the switch was last set to, if it has been set since start-up.
    fn position(&self, switch: SwitchId) -> Option<LegPosition>;
    /// Whether some locomotive's route or body holds the switch.
    fn is_locked(&self, switch: SwitchId) -> bool;
}

/// Why a unit cannot be locked.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum Conflict {
    #[error("{holder} holds edge {edge_name} from {lo_s_mm:.0} to {hi_s_mm:.0} mm")]
    Track {
        holder: LocoId,
        edge: EdgeId,
        edge_name: String,
        lo_s_mm: f64,
        hi_s_mm: f64,
    },
    #[error("switch {switch_name} is locked {held} for {holder}; the route needs it {wanted}")]
    Switch {
        holder: LocoId,
        switch: SwitchId,
        switch_name: String,
        held: LegPosition,
        wanted: LegPosition,
    },
    #[error(
        "{holder} and the route meet within the fouling point of switch {switch_name} on edge \
         {edge_name}"
    )]
    Fouling {
        holder: LocoId,
        switch: SwitchId,
        switch_name: String,
        edge: EdgeId,
        edge_name: String,
    },
}

impl Conflict {
    /// The locomotive in the way.
    pub fn holder(&self) -> LocoId {
        match self {
            Conflict::Track { holder, .. }
            | Conflict::Switch { holder, .. }
            | Conflict::Fouling { holder, .. } => *holder,
        }
    }
}

/// What one locomotive holds.
#[derive(Clone, Debug, Default, PartialEq)]
struct Holding {
    /// Under the standing train.
    standing: Vec<LockUnit>,
    /// Locked for the current move, not yet released behind the train.
    moving: Vec<LockUnit>,
}

impl Holding {
    fn units(&self) -> impl Iterator<Item = &LockUnit> {
        self.standing.iter().chain(&self.moving)
    }
}

/// The yard's route locks.
#[derive(Clone, Debug)]
pub struct Interlocking {
    edge_names: Vec<String>,
    switch_names: Vec<String>,
    holdings: BTreeMap<LocoId, Holding>,
    /// The position each switch was last locked in.
    last_position: Vec<Option<LegPosition>>,
}

impl Interlocking {
    /// No locks, no switch positions known, for the plan `graph`.
    pub fn new(graph: &TrackGraph) -> Self {
        Self {
            edge_names: graph.edges().iter().map(|e| e.name.clone()).collect(),
            switch_names: graph.switches().iter().map(|s| s.name.clone()).collect(),
            holdings: BTreeMap::new(),
            last_position: vec![None; graph.switches().len()],
        }
    }

    /// Whether `loco` could lock `unit` now; the first conflict with another locomotive otherwise.
    pub fn check(&self, loco: LocoId, unit: &LockUnit) -> Result<(), Conflict> {
        for (&holder, holding) in self.holdings.iter().filter(|(l, _)| **l != loco) {
            for held in holding.units() {
                if let Some(conflict) = self.conflict(holder, &unit.item, &held.item) {
                    return Err(conflict);
                }
            }
        }
        Ok(())
    }

    /// Locks all of `units` for `loco`'s current move, or none of them.
    pub fn lock_units(&mut self, loco: LocoId, units: &[LockUnit]) -> Result<(), Conflict> {
        for unit in units {
            self.check(loco, unit)?;
        }
        for unit in units {
            self.take(loco, unit);
        }
        Ok(())
    }

    /// Locks every unit of `mv` for `loco`, or none; what it stood on is then covered by the move.
    pub fn lock_route(&mut self, loco: LocoId, mv: &PlannedMove) -> Result<(), Conflict> {
        self.lock_units(loco, &mv.units)?;
        self.depart(loco);
        Ok(())
    }

    /// Locks `units` in order up to the first that conflicts; returns how many were locked and the
    /// conflict that stopped it, if any.
    pub fn lock_prefix(&mut self, loco: LocoId, units: &[LockUnit]) -> (usize, Option<Conflict>) {
        for (i, unit) in units.iter().enumerate() {
            if let Err(conflict) = self.check(loco, unit) {
                return (i, Some(conflict));
            }
            self.take(loco, unit);
        }
        (units.len(), None)
    }

    /// Locks more of `mv` for `loco`, from unit `already` on, up to the first conflict; once what
    /// it stands on is part of the move's locks, the standing locks are dropped. Returns the number
    /// of `mv`'s units now locked and the conflict in the way.
    pub fn lock_move_prefix(
        &mut self,
        loco: LocoId,
        mv: &PlannedMove,
        already: usize,
    ) -> (usize, Option<Conflict>) {
        let rest = mv.units.get(already..).unwrap_or(&[]);
        let (n, conflict) = self.lock_prefix(loco, rest);
        let locked = already + n;
        let standing_part = mv
            .units
            .iter()
            .take_while(|u| u.needed_from_mm == f64::NEG_INFINITY)
            .count();
        if locked >= standing_part && locked > 0 {
            self.depart(loco);
        }
        (locked, conflict)
    }

    /// Places `loco` standing on `units` (replacing whatever it held), if nobody else holds them.
    pub fn stand(&mut self, loco: LocoId, units: &[LockUnit]) -> Result<(), Conflict> {
        for unit in units {
            self.check(loco, unit)?;
        }
        for unit in units {
            self.remember_position(unit);
        }
        self.holdings.insert(
            loco,
            Holding {
                standing: units.to_vec(),
                moving: Vec::new(),
            },
        );
        Ok(())
    }

    /// `loco` has arrived at the end of `mv`: it now holds only what it stands on.
    pub fn arrive(&mut self, loco: LocoId, mv: &PlannedMove) {
        for unit in &mv.standing_at_stop {
            self.remember_position(unit);
        }
        self.holdings.insert(
            loco,
            Holding {
                standing: mv.standing_at_stop.clone(),
                moving: Vec::new(),
            },
        );
    }

    /// Frees the current move's units the train's rear has cleared (rear at `rear_along_mm` along
    /// the move); returns how many were freed.
    pub fn release_behind(&mut self, loco: LocoId, rear_along_mm: f64) -> usize {
        let Some(holding) = self.holdings.get_mut(&loco) else {
            return 0;
        };
        let before = holding.moving.len();
        holding.moving.retain(|u| u.clear_mm > rear_along_mm);
        before - holding.moving.len()
    }

    /// `loco` stopped short of its move's end with its front at `front_along_mm` along the move:
    /// the move's units ahead of the front are freed, and it holds the rest standing.
    pub fn halt(&mut self, loco: LocoId, front_along_mm: f64) {
        let Some(holding) = self.holdings.get_mut(&loco) else {
            return;
        };
        let moving = std::mem::take(&mut holding.moving);
        holding.standing.extend(
            moving
                .into_iter()
                .filter(|u| u.needed_from_mm <= front_along_mm),
        );
    }

    /// Frees everything `loco` holds.
    pub fn release_all(&mut self, loco: LocoId) {
        self.holdings.remove(&loco);
    }

    /// Everything `loco` holds: what it stands on, then its move's locks.
    pub fn held_by(&self, loco: LocoId) -> Vec<&LockUnit> {
        self.holdings
            .get(&loco)
            .map(|h| h.units().collect())
            .unwrap_or_default()
    }

    /// The locomotives holding track on `edge`, sorted.
    pub fn holders_of_edge(&self, edge: EdgeId) -> Vec<LocoId> {
        self.holdings
            .iter()
            .filter(|(_, h)| {
                h.units()
                    .any(|u| matches!(&u.item, LockItem::Track(s) if s.edge == edge))
            })
            .map(|(l, _)| *l)
            .collect()
    }

    /// The first pair of locomotives holding conflicting units, if any (an invariant check).
    pub fn find_conflict(&self) -> Option<(LocoId, Conflict)> {
        for (&a, holding_a) in &self.holdings {
            for (&b, holding_b) in self.holdings.range(a..).filter(|(l, _)| **l != a) {
                for ua in holding_a.units() {
                    for ub in holding_b.units() {
                        if let Some(c) = self.conflict(b, &ua.item, &ub.item) {
                            return Some((a, c));
                        }
                    }
                }
            }
        }
        None
    }

    fn depart(&mut self, loco: LocoId) {
        if let Some(holding) = self.holdings.get_mut(&loco) {
            holding.standing.clear();
        }
    }

    fn take(&mut self, loco: LocoId, unit: &LockUnit) {
        self.remember_position(unit);
        self.holdings
            .entry(loco)
            .or_default()
            .moving
            .push(unit.clone());
    }

    fn remember_position(&mut self, unit: &LockUnit) {
        if let LockItem::Switch { switch, leg, .. } = &unit.item
            && let Some(slot) = self.last_position.get_mut(switch.index())
        {
            *slot = Some(*leg);
        }
    }

    fn edge_name(&self, edge: EdgeId) -> String {
        self.edge_names
            .get(edge.index())
            .cloned()
            .unwrap_or_else(|| format!("#{}", edge.index()))
    }

    fn switch_name(&self, switch: SwitchId) -> String {
        self.switch_names
            .get(switch.index())
            .cloned()
            .unwrap_or_else(|| format!("#{}", switch.index()))
    }

    fn fouling(&self, holder: LocoId, switch: SwitchId, edge: EdgeId) -> Conflict {
        Conflict::Fouling {
            holder,
            switch,
            switch_name: self.switch_name(switch),
            edge,
            edge_name: self.edge_name(edge),
        }
    }

    /// Whether `wanted` conflicts with `held` (held by `holder`).
    fn conflict(&self, holder: LocoId, wanted: &LockItem, held: &LockItem) -> Option<Conflict> {
        let in_zone = |zones: &[Span], track: &Span| zones.iter().any(|z| z.overlaps(track));
        match (wanted, held) {
            (LockItem::Track(a), LockItem::Track(b)) => a.overlaps(b).then(|| Conflict::Track {
                holder,
                edge: b.edge,
                edge_name: self.edge_name(b.edge),
                lo_s_mm: b.lo_s_mm,
                hi_s_mm: b.hi_s_mm,
            }),
            (
                LockItem::Switch {
                    switch: sa,
                    leg: la,
                    ..
                },
                LockItem::Switch {
                    switch: sb,
                    leg: lb,
                    ..
                },
            ) => (sa == sb && la != lb).then(|| Conflict::Switch {
                holder,
                switch: *sb,
                switch_name: self.switch_name(*sb),
                held: *lb,
                wanted: *la,
            }),
            (
                LockItem::Switch {
                    switch,
                    fouling_zones,
                    ..
                },
                LockItem::Track(track),
            )
            | (
                LockItem::Track(track),
                LockItem::Switch {
                    switch,
                    fouling_zones,
                    ..
                },
            ) => in_zone(fouling_zones, track).then(|| self.fouling(holder, *switch, track.edge)),
        }
    }
}

impl SwitchState for Interlocking {
    fn position(&self, switch: SwitchId) -> Option<LegPosition> {
        self.last_position.get(switch.index()).copied().flatten()
    }

    fn is_locked(&self, switch: SwitchId) -> bool {
        self.holdings.values().any(|h| {
            h.units()
                .any(|u| matches!(&u.item, LockItem::Switch { switch: s, .. } if *s == switch))
        })
    }
}
