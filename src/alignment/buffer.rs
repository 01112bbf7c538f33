//! The time-alignment buffer: the last `window_s` (data time, from the network's
//! [`super::clock::DataClock`]) of plots and reference positions, bounded by a plot cap
//! with the oldest evicted first, counted.

use std::collections::VecDeque;

use super::Observations;
use crate::config::Config;
use crate::domain::{Plot, ReferencePoint};

pub struct Buffer {
    window_s: f64,
    max_plots: usize,
    plots: VecDeque<Plot>,
    references: VecDeque<ReferencePoint>,
    newest_s: f64,
    /// Plots dropped because the cap was reached.
    pub evicted_cap: u64,
    /// Plots dropped because they left the window.
    pub evicted_window: u64,
}

/// A frozen copy to register on, outside any lock.
pub struct Snapshot {
    plots: Vec<Plot>,
    references: Vec<ReferencePoint>,
    newest_s: f64,
    window_s: f64,
}

impl Snapshot {
    pub fn observations(&self, config: &Config) -> Observations {
        Observations::collect(config, &self.plots, &self.references, self.window_s)
    }

    pub fn newest_time(&self) -> Option<f64> {
        self.newest_s.is_finite().then_some(self.newest_s)
    }
}

impl Buffer {
    pub fn new(config: &Config) -> Buffer {
        Buffer {
            window_s: config.registration.window_s,
            max_plots: config.registration.buffer_max_plots,
            plots: VecDeque::new(),
            references: VecDeque::new(),
            newest_s: f64::NEG_INFINITY,
            evicted_cap: 0,
            evicted_window: 0,
        }
    }

    /// Takes a reloaded configuration's window and cap (applied from the next push on).
    pub fn retune(&mut self, config: &Config) {
        self.window_s = config.registration.window_s;
        self.max_plots = config.registration.buffer_max_plots;
    }

    pub fn data_time(&self) -> Option<f64> {
        self.newest_s.is_finite().then_some(self.newest_s)
    }

    pub fn len(&self) -> usize {
        self.plots.len()
    }

    pub fn is_empty(&self) -> bool {
        self.plots.is_empty()
    }

    pub fn reference_len(&self) -> usize {
        self.references.len()
    }

    /// Takes plots (after [`Buffer::advance`] to their data time); plots already outside
    /// the window are dropped at once, counted.
    pub fn push_plots(&mut self, plots: Vec<Plot>) {
        for p in plots {
            if self.is_stale(p.time_s) {
                self.evicted_window += 1;
            } else {
                self.plots.push_back(p);
            }
        }
        self.evict();
    }

    pub fn push_references(&mut self, refs: Vec<ReferencePoint>) {
        self.references.extend(refs);
        self.evict();
    }

    /// Moves the data time to the network clock's `now_s`; it never goes back.
    pub fn advance(&mut self, now_s: Option<f64>) {
        if let Some(t) = now_s {
            self.newest_s = self.newest_s.max(t);
        }
    }

    /// Whether a plot at `time_s` would leave the window at once.
    pub fn is_stale(&self, time_s: f64) -> bool {
        time_s < self.newest_s - self.window_s
    }

    /// Arrival order is close to time order, so the front holds the oldest.
    fn evict(&mut self) {
        let oldest = self.newest_s - self.window_s;
        while self.plots.len() > self.max_plots {
            self.plots.pop_front();
            self.evicted_cap += 1;
        }
        while self.plots.front().is_some_and(|p| p.time_s < oldest) {
            self.plots.pop_front();
            self.evicted_window += 1;
        }
        while self.references.len() > self.max_plots
            || self.references.front().is_some_and(|r| r.time_s < oldest)
        {
            self.references.pop_front();
        }
    }

    /// Only the plots within `span_s` of the newest (for live quality figures).
    pub fn recent_snapshot(&self, span_s: f64) -> Snapshot {
        let from = self.newest_s - span_s;
        let mut plots: Vec<Plot> = self
            .plots
            .iter()
            .rev()
            .take_while(|p| p.time_s >= from)
            .cloned()
            .collect();
        plots.reverse();
        Snapshot {
            plots,
            references: Vec::new(),
            newest_s: self.newest_s,
            window_s: span_s,
        }
    }

    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            plots: self.plots.iter().cloned().collect(),
            references: self.references.iter().cloned().collect(),
            newest_s: self.newest_s,
            window_s: self.window_s,
        }
    }
}
