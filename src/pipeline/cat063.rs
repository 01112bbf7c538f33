//! CAT063 for downstream trackers: each radar's estimate in force as a sensor status
//! message, every `asterix.cat063_period_s` and at once when a run publishes new
//! estimates. Only an accepted, absolute estimate is sent as biases; any other state is
//! said in I063/060 with no bias item (docs/ASTERIX.md "CAT063 out").

use std::sync::Arc;
use std::time::Duration;

use tokio::sync::watch;
use tokio_util::sync::CancellationToken;

use super::consumer::{ClockFigures, Reader};
use super::runner::Estimates;
use crate::asterix::cat063::{self, Connection, RangeBias, SensorStatus};
use crate::asterix::time_of_day;
use crate::config::Config;
use crate::domain::RadarIdx;
use crate::domain::params::Datum;
use crate::ingest::Live;
use crate::output::{self, Publisher};
use crate::registration::Status;
use crate::registration::integrity::RadarExclusion;
use crate::storage::StoredEstimate;

/// What one radar's message is made from.
pub(crate) struct RadarState<'a> {
    pub(crate) in_force: Option<&'a StoredEstimate>,
    pub(crate) latest: Option<&'a StoredEstimate>,
    /// Its primary channel's estimate in force, where it has one (`[radar.psr]`).
    pub(crate) psr: Option<&'a StoredEstimate>,
    /// Its newest plot against the network's data time; `None` before its first.
    pub(crate) clock: Option<ClockFigures>,
}

/// The connection status a radar's state says, and whether its biases may be sent.
fn connection(config: &Config, s: &RadarState<'_>) -> (Connection, bool) {
    let silent = s
        .clock
        .is_none_or(|c| c.offset_s < -config.asterix.cat063_silence_s);
    if silent {
        return (Connection::NotConnected, false);
    }
    let drifting = |e: Option<&StoredEstimate>| {
        e.and_then(|e| e.estimate.integrity.as_ref())
            .is_some_and(|t| t.excluded == Some(RadarExclusion::ClockDrift))
    };
    match s.in_force {
        // Biases only from an accepted estimate in an absolute datum, and only while
        // the newest run did not find the radar's clock drifting.
        Some(e)
            if e.estimate.status == Status::Accepted
                && e.estimate.datum == Some(Datum::Absolute)
                && !drifting(s.latest) =>
        {
            (Connection::Operational, true)
        }
        Some(_) => (Connection::Degraded, false),
        None if s
            .latest
            .is_some_and(|l| l.estimate.status != Status::InsufficientData) =>
        {
            (Connection::Degraded, false)
        }
        None => (Connection::Initialization, false),
    }
}

/// One radar's message; `None` for a radar without SAC/SIC (a tracker could not name it).
pub(crate) fn sensor_status(
    config: &Config,
    radar: RadarIdx,
    state: &RadarState<'_>,
    now_s: f64,
) -> Option<SensorStatus> {
    let sensor = config.network.radar(radar).sac_sic?;
    let a = &config.asterix;
    let (mut con, biases) = connection(config, state);
    let mut status = SensorStatus {
        system: (a.system_sac, a.system_sic),
        service: Some(a.service_id),
        time_of_day_s: Some(time_of_day(now_s)),
        sensor,
        connection: None,
        time_bias_s: None,
        ssr_range: None,
        ssr_azimuth_bias_deg: None,
        psr_range: None,
        psr_azimuth_bias_deg: None,
        psr_elevation_bias_deg: None,
    };
    if let Some(e) = state.in_force.filter(|_| biases) {
        let p = &e.estimate.params;
        status.ssr_range = range_bias(p);
        status.ssr_azimuth_bias_deg = p.azimuth_offset_deg;
        status.time_bias_s = p.time_offset_s;
        // The primary's own set where it is accepted in the absolute datum; otherwise
        // its plots are corrected with the secondary's, and no PSR item is sent.
        if let Some(psr) = state.psr.filter(|e| {
            e.estimate.status == Status::Accepted && e.estimate.datum == Some(Datum::Absolute)
        }) {
            status.psr_range = range_bias(&psr.estimate.params);
            status.psr_azimuth_bias_deg = psr.estimate.params.azimuth_offset_deg;
        }
        if !status.fits() {
            // A bias beyond its item's range is left out by the encoder: say so.
            con = Connection::Degraded;
        }
    }
    status.connection = Some(con);
    Some(status)
}

/// I063/080 or /090 from an estimate's range terms. One item carries gain and offset:
/// where the model holds one of them at zero, zero is what gridlock corrects with, so
/// zero is what is said.
fn range_bias(p: &crate::domain::ParamValues) -> Option<RangeBias> {
    (p.range_offset_m.is_some() || p.range_gain.is_some()).then(|| RangeBias {
        gain: p.range_gain.unwrap_or(0.0),
        bias_m: p.range_offset_m.unwrap_or(0.0),
    })
}

/// Every radar's message, packed into CAT063 datagrams of at most [`output::MAX_DATAGRAM`].
pub(crate) fn cat063_datagrams(messages: &[SensorStatus]) -> Vec<Vec<u8>> {
    output::datagrams(cat063::CATEGORY, messages, cat063::encode)
}

/// Sends every radar's status each period, and when the estimates change, until
/// shutdown.
pub(crate) async fn run(
    publisher: Arc<Publisher>,
    reader: Reader,
    mut estimates: watch::Receiver<Arc<Estimates>>,
    live: watch::Receiver<Arc<Live>>,
    shutdown: CancellationToken,
) {
    if !publisher.sends_cat063() {
        return;
    }
    let period = Duration::from_secs_f64(live.borrow().config.asterix.cat063_period_s);
    let mut ticker = tokio::time::interval(period);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => break,
            _ = ticker.tick() => {}
            changed = estimates.changed() => {
                if changed.is_err() {
                    break;
                }
            }
        }
        let Ok(figures) = reader.figures().await else {
            break;
        };
        let config = live.borrow().config.clone();
        let in_force = estimates.borrow_and_update().clone();
        let now_s = crate::ingest::parse::wall_now_s();
        let messages: Vec<SensorStatus> = config
            .network
            .indexed_radars()
            .filter_map(|(i, _)| {
                let state = RadarState {
                    in_force: in_force.in_force(i),
                    latest: in_force.latest(i),
                    psr: config
                        .network
                        .psr_channel(i)
                        .and_then(|c| in_force.in_force(c)),
                    clock: figures.clocks.get(i.index()).copied().flatten(),
                };
                sensor_status(&config, i, &state, now_s)
            })
            .collect();
        publisher.send_cat063(&cat063_datagrams(&messages), messages.len());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::asterix::Record;
    use crate::asterix::cat063::{ANGLE_LSB_DEG, GAIN_LSB, RANGE_BIAS_LSB_M, UAP};
    use crate::config::fixture::{TestRadar, network_toml};

    fn config() -> Config {
        let radars = [
            TestRadar {
                id: "A",
                extra: "sac = 25\nsic = 1",
            },
            TestRadar {
                id: "B",
                extra: "sac = 25\nsic = 2",
            },
            TestRadar { id: "C", extra: "" },
        ];
        Config::from_toml(&network_toml(&radars, "", "")).unwrap()
    }

    fn stored(status: Status, datum: Option<Datum>) -> StoredEstimate {
        let mut estimate = crate::storage::tests::example_estimate();
        estimate.status = status;
        estimate.datum = datum;
        StoredEstimate {
            run_id: 4,
            estimated_at: "2026-12-25T00:00:00.000Z".into(),
            estimate,
        }
    }

    fn clock(offset_s: f64) -> Option<ClockFigures> {
        Some(ClockFigures {
            newest_time: 1.7e9,
            offset_s,
            jumps_back: 0,
            stale: 0,
            last_jump: None,
            last_stale: None,
        })
    }

    fn status(e: Option<&StoredEstimate>, clock: Option<ClockFigures>) -> SensorStatus {
        let state = RadarState {
            in_force: e,
            latest: e,
            psr: None,
            clock,
        };
        sensor_status(&config(), RadarIdx(1), &state, 1_766_620_800.5).unwrap()
    }

    #[test]
    fn an_accepted_absolute_estimate_goes_out_as_its_biases() {
        let e = stored(Status::Accepted, Some(Datum::Absolute));
        let s = status(Some(&e), clock(-1.0));
        assert_eq!((s.system, s.sensor), ((0, 1), (25, 2)));
        assert_eq!(s.connection, Some(Connection::Operational));
        let d = cat063_datagrams(std::slice::from_ref(&s));
        assert_eq!((d.len(), d[0][0]), (1, 63));
        let back = cat063::decode(&Record::parse(UAP, &d[0][3..]).unwrap()).unwrap();
        let p = &e.estimate.params;
        let r = back.ssr_range.unwrap();
        let close = |a: f64, b: f64, lsb: f64| assert!((a - b).abs() <= lsb / 2.0, "{a} {b}");
        close(r.bias_m, p.range_offset_m.unwrap(), RANGE_BIAS_LSB_M);
        // The example does not estimate its gain: the model's zero is what is said.
        close(r.gain, 0.0, GAIN_LSB);
        close(
            back.ssr_azimuth_bias_deg.unwrap(),
            p.azimuth_offset_deg.unwrap(),
            ANGLE_LSB_DEG,
        );
        assert_eq!(back.time_bias_s, None, "a time offset it did not estimate");
        assert_eq!((back.psr_range, back.psr_azimuth_bias_deg), (None, None));
    }

    #[test]
    fn an_accepted_primary_channel_goes_out_as_the_psr_items_and_no_other_does() {
        let e = stored(Status::Accepted, Some(Datum::Absolute));
        let mut psr = stored(Status::Accepted, Some(Datum::Absolute));
        psr.estimate.params.range_offset_m = Some(-312.5);
        psr.estimate.params.azimuth_offset_deg = Some(0.2);
        psr.estimate.params.range_gain = Some(3e-4);
        let with = |psr: &StoredEstimate| {
            let state = RadarState {
                in_force: Some(&e),
                latest: Some(&e),
                psr: Some(psr),
                clock: clock(0.0),
            };
            let s = sensor_status(&config(), RadarIdx(1), &state, 0.0).unwrap();
            let d = cat063_datagrams(std::slice::from_ref(&s));
            cat063::decode(&Record::parse(UAP, &d[0][3..]).unwrap()).unwrap()
        };
        let back = with(&psr);
        let r = back.psr_range.unwrap();
        assert!((r.bias_m + 312.5).abs() <= RANGE_BIAS_LSB_M / 2.0, "{r:?}");
        assert!((r.gain - 3e-4).abs() <= GAIN_LSB / 2.0, "{r:?}");
        assert!((back.psr_azimuth_bias_deg.unwrap() - 0.2).abs() <= ANGLE_LSB_DEG / 2.0);
        assert!(back.ssr_range.is_some(), "the secondary's set beside it");
        psr.estimate.status = Status::InsufficientData;
        let back = with(&psr);
        assert_eq!((back.psr_range, back.psr_azimuth_bias_deg), (None, None));
        assert_eq!(back.connection, Some(Connection::Operational));
    }

    #[test]
    fn any_other_state_is_said_without_biases() {
        let no_biases = |s: &SensorStatus| {
            s.ssr_range.is_none() && s.ssr_azimuth_bias_deg.is_none() && s.time_bias_s.is_none()
        };
        let relative = stored(Status::Accepted, Some(Datum::Relative));
        let held = stored(Status::Held, Some(Datum::Absolute));
        let failed = stored(Status::Inconsistent, Some(Datum::Absolute));
        let absolute = stored(Status::Accepted, Some(Datum::Absolute));
        for (e, clock, expected) in [
            (Some(&relative), clock(0.0), Connection::Degraded),
            (Some(&held), clock(0.0), Connection::Degraded),
            (None, clock(0.0), Connection::Initialization),
            (Some(&absolute), clock(-61.0), Connection::NotConnected),
            (Some(&absolute), None, Connection::NotConnected),
        ] {
            let s = status(e, clock);
            assert_eq!(s.connection, Some(expected), "{e:?}");
            assert!(no_biases(&s), "{s:?}");
        }
        let state = RadarState {
            in_force: None,
            latest: Some(&failed),
            psr: None,
            clock: clock(0.0),
        };
        let s = sensor_status(&config(), RadarIdx(1), &state, 0.0).unwrap();
        assert_eq!(s.connection, Some(Connection::Degraded));
        let unnamed = RadarState {
            in_force: Some(&absolute),
            latest: None,
            psr: None,
            clock: clock(0.0),
        };
        assert!(sensor_status(&config(), RadarIdx(2), &unnamed, 0.0).is_none());
    }

    #[test]
    fn a_bias_beyond_its_item_degrades_the_status() {
        let mut e = stored(Status::Accepted, Some(Datum::Absolute));
        e.estimate.params.time_offset_s = Some(50.0);
        let s = status(Some(&e), clock(0.0));
        assert_eq!(s.connection, Some(Connection::Degraded));
    }
}
