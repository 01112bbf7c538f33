//! The network's data clock: what "now" means for the buffer window and track ageing.
//!
//! Each radar's newest plot time counts while the radar was heard within
//! [`SILENT_AFTER`] of wall time; the data time is the lower median of those. One radar
//! whose clock runs ahead therefore cannot move it (with two radars the earlier one
//! rules), so no single station can evict the others' plots or age out their tracks; a
//! replay or an accelerated demo moves it because every radar moves together. Plots far
//! ahead of the wall clock never get this far: ingest refuses them
//! (`server.max_time_ahead_s`).

use std::time::{Duration, Instant};

use crate::domain::RadarIdx;

/// A radar not heard from for this long (wall time) no longer holds the clock back.
pub const SILENT_AFTER: Duration = Duration::from_secs(30);

/// A radar's plot this much older than its newest counts as a backward clock jump.
pub const JUMP_BACK_S: f64 = 60.0;

/// One radar's view of time.
#[derive(Debug, Clone, Copy)]
pub struct RadarClock {
    pub newest_s: f64,
    heard: Instant,
    /// Plots that arrived more than [`JUMP_BACK_S`] before the radar's newest.
    pub jumps_back: u64,
    /// Plots that arrived already outside the window (older than data time − window).
    pub stale: u64,
    pub last_jump: Option<Instant>,
    pub last_stale: Option<Instant>,
}

#[derive(Debug, Default)]
pub struct DataClock {
    radars: Vec<Option<RadarClock>>,
}

/// The lower median of the given times: no single one of several can move it ahead.
pub fn quorum_time(mut times: Vec<f64>) -> Option<f64> {
    times.retain(|t| t.is_finite());
    if times.is_empty() {
        return None;
    }
    times.sort_by(f64::total_cmp);
    Some(times[(times.len() - 1) / 2])
}

impl DataClock {
    /// Takes one plot's time; returns whether it is a backward jump of its radar's clock.
    pub fn observe(&mut self, radar: RadarIdx, time_s: f64, heard: Instant) -> bool {
        let i = radar.index();
        if self.radars.len() <= i {
            self.radars.resize(i + 1, None);
        }
        let slot = self.radars[i].get_or_insert(RadarClock {
            newest_s: time_s,
            heard,
            jumps_back: 0,
            stale: 0,
            last_jump: None,
            last_stale: None,
        });
        slot.heard = slot.heard.max(heard);
        let jumped = time_s < slot.newest_s - JUMP_BACK_S;
        if jumped {
            slot.jumps_back += 1;
            slot.last_jump = Some(heard);
        }
        slot.newest_s = slot.newest_s.max(time_s);
        jumped
    }

    /// Counts a plot of `radar` that arrived outside the window.
    pub fn stale(&mut self, radar: RadarIdx, at: Instant) {
        if let Some(Some(c)) = self.radars.get_mut(radar.index()) {
            c.stale += 1;
            c.last_stale = Some(at);
        }
    }

    /// The data time: the quorum of the radars heard recently (of all radars when none
    /// was, so a paused feed keeps its last time).
    pub fn now(&self, wall: Instant) -> Option<f64> {
        let heard: Vec<&RadarClock> = self.radars.iter().flatten().collect();
        let live: Vec<f64> = heard
            .iter()
            .filter(|c| wall.saturating_duration_since(c.heard) <= SILENT_AFTER)
            .map(|c| c.newest_s)
            .collect();
        if live.is_empty() {
            quorum_time(heard.iter().map(|c| c.newest_s).collect())
        } else {
            quorum_time(live)
        }
    }

    pub fn radar(&self, radar: RadarIdx) -> Option<&RadarClock> {
        self.radars.get(radar.index()).and_then(Option::as_ref)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_radar_ahead_does_not_move_the_data_time() {
        let now = Instant::now();
        let r: Vec<RadarIdx> = RadarIdx::all(3).collect();
        let mut c = DataClock::default();
        for &radar in &r {
            c.observe(radar, 1000.0, now);
        }
        c.observe(r[1], 8200.0, now);
        assert_eq!(c.now(now), Some(1000.0));
        // Two radars: the earlier rules.
        let mut two = DataClock::default();
        two.observe(r[0], 1000.0, now);
        two.observe(r[1], 8200.0, now);
        assert_eq!(two.now(now), Some(1000.0));
    }

    #[test]
    fn every_radar_moving_together_moves_it_and_a_silent_one_stops_counting() {
        let now = Instant::now();
        let r: Vec<RadarIdx> = RadarIdx::all(2).collect();
        let mut c = DataClock::default();
        c.observe(r[0], 1000.0, now);
        c.observe(r[1], 1000.0, now);
        let later = now + SILENT_AFTER + Duration::from_secs(1);
        c.observe(r[1], 5000.0, later);
        assert_eq!(c.now(now), Some(1000.0));
        assert_eq!(c.now(later), Some(5000.0), "radar 0 went silent");
        assert!(c.observe(r[1], 100.0, later), "a jump back");
        assert_eq!(c.radar(r[1]).unwrap().jumps_back, 1);
    }

    #[test]
    fn quorum_is_the_lower_median() {
        assert_eq!(quorum_time(vec![]), None);
        assert_eq!(quorum_time(vec![3.0]), Some(3.0));
        assert_eq!(quorum_time(vec![5.0, 1.0, 9.0, 2.0]), Some(2.0));
        assert_eq!(quorum_time(vec![5.0, 1.0, 9.0]), Some(5.0));
    }
}
