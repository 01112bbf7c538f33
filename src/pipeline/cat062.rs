//! CAT062 for downstream trackers: every live corrected track, each
//! `asterix.cat062_period_s`, with stable track numbers.

use std::collections::HashMap;
use std::time::Duration;

use tokio_util::sync::CancellationToken;

use super::consumer::Reader;
use crate::asterix::cat062::{self, SystemTrack};
use crate::asterix::{m_to_flight_level, time_of_day};
use crate::config::Config;
use crate::geometry::Frame;
use crate::ingest::Live;
use crate::output::{self, Publisher};
use crate::tracks::TrackView;
use std::sync::Arc;
use tokio::sync::watch;

/// Stable CAT062 track numbers (I062/040) per track key, reused once a track is gone.
#[derive(Default)]
struct TrackNumbers {
    by_key: HashMap<String, u16>,
    next: u16,
}

impl TrackNumbers {
    fn assign(&mut self, live: &[TrackView]) -> Vec<u16> {
        self.by_key
            .retain(|k, _| live.iter().any(|t| &t.target == k));
        live.iter()
            .map(|t| {
                if let Some(n) = self.by_key.get(&t.target) {
                    return *n;
                }
                // Next number not in use; at most 65 536 tracks are numbered at once.
                let in_use: std::collections::HashSet<u16> =
                    self.by_key.values().copied().collect();
                let mut n = self.next;
                for _ in 0..=u16::MAX {
                    if !in_use.contains(&n) {
                        break;
                    }
                    n = n.wrapping_add(1);
                }
                self.next = n.wrapping_add(1);
                self.by_key.insert(t.target.clone(), n);
                n
            })
            .collect()
    }
}

/// One track as CAT062: position in the frame's terms (WGS84 and, in the flat frame,
/// Cartesian from the origin), velocity east/north, flight level from the height by the
/// standard atmosphere, address when the identity is one.
pub(crate) fn system_track(config: &Config, t: &TrackView, number: u16) -> SystemTrack {
    let p = &t.position;
    let (lat_lon_deg, xy_m, height_m) = match config.network.frame {
        Frame::Wgs84 => (p.lat_deg.zip(p.lon_deg), None, p.alt_m),
        Frame::Flat => {
            let xy = p.x_m.zip(p.y_m);
            let ll = config.origin.as_ref().zip(xy).map(|(o, (x, y))| {
                let g = o.from_tangent_plane(x, y, 0.0);
                (g.lat_rad.to_degrees(), g.lon_rad.to_degrees())
            });
            (ll, xy, p.alt_m)
        }
    };
    let address = (t.target.len() == 6)
        .then(|| u32::from_str_radix(&t.target, 16).ok())
        .flatten();
    SystemTrack {
        track_number: number,
        time_of_day_s: time_of_day(t.time),
        lat_lon_deg,
        xy_m,
        vx_mps: t.vx_mps,
        vy_mps: t.vy_mps,
        flight_level: height_m.map(m_to_flight_level),
        address,
    }
}

/// Packs records into CAT062 datagrams of at most [`output::MAX_DATAGRAM`] octets.
pub(crate) fn cat062_datagrams(config: &Config, tracks: &[SystemTrack]) -> Vec<Vec<u8>> {
    let a = &config.asterix;
    output::datagrams(cat062::CATEGORY, tracks, |t, out| {
        cat062::encode(t, a.system_sac, a.system_sic, a.service_id, out)
    })
}

/// Sends every live track as CAT062 each period until shutdown.
pub(crate) async fn run(
    publisher: Arc<Publisher>,
    reader: Reader,
    live: watch::Receiver<Arc<Live>>,
    shutdown: CancellationToken,
) {
    if !publisher.sends_cat062() {
        return;
    }
    let period = Duration::from_secs_f64(live.borrow().config.asterix.cat062_period_s);
    let mut ticker = tokio::time::interval(period);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut numbers = TrackNumbers::default();
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => break,
            _ = ticker.tick() => {
                let Ok(views) = reader.tracks(false).await else {
                    break;
                };
                if views.is_empty() {
                    continue;
                }
                let config = live.borrow().config.clone();
                let tracks: Vec<SystemTrack> = numbers
                    .assign(&views)
                    .into_iter()
                    .zip(&views)
                    .map(|(n, v)| system_track(&config, v, n))
                    .collect();
                publisher.send_cat062(&cat062_datagrams(&config, &tracks), tracks.len());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tracks::Position;

    fn view(target: &str) -> TrackView {
        TrackView {
            target: target.into(),
            time: 1_700_000_000.5,
            position: Position {
                x_m: Some(1000.0),
                y_m: Some(-2000.0),
                lat_deg: None,
                lon_deg: None,
                alt_m: None,
            },
            vx_mps: 200.0,
            vy_mps: -10.0,
            position_sigma_m: 30.0,
            radars: vec!["A".into()],
            updates: 3,
            detail: None,
        }
    }

    #[test]
    fn track_numbers_are_stable_and_reused() {
        let mut n = TrackNumbers::default();
        let a = n.assign(&[view("AAAAAA"), view("BBBBBB")]);
        assert_eq!(a, vec![0, 1]);
        assert_eq!(n.assign(&[view("BBBBBB"), view("CCCCCC")]), vec![1, 2]);
        assert_eq!(n.assign(&[view("DDDDDD")]), vec![3]);
    }

    #[test]
    fn many_tracks_split_into_datagrams() {
        let config = Config::from_toml(
            "[network]\nmaster = \"A\"\norigin_lat_deg = 48.0\norigin_lon_deg = 2.0\n\
             [[radar]]\nid = \"A\"\nx_m = 0.0\ny_m = 0.0\nrange_sigma_m = 50.0\nazimuth_sigma_deg = 0.1\n",
        )
        .unwrap();
        let t = system_track(&config, &view("3C660C"), 7);
        assert_eq!(t.address, Some(0x3C660C));
        assert_eq!(t.xy_m, Some((1000.0, -2000.0)));
        let (lat, lon) = t.lat_lon_deg.unwrap();
        assert!(
            (lat - 47.982).abs() < 1e-3 && (lon - 2.0134).abs() < 1e-3,
            "{lat} {lon}"
        );
        assert_eq!(system_track(&config, &view("g1"), 7).address, None);
        let tracks = vec![t; 100];
        let d = cat062_datagrams(&config, &tracks);
        assert!(d.len() > 1);
        assert!(
            d.iter()
                .all(|d| d.len() <= output::MAX_DATAGRAM && d[0] == 62)
        );
        let records: usize = d
            .iter()
            .map(|d| u16::from_be_bytes([d[1], d[2]]) as usize - 3)
            .sum();
        let mut one = Vec::new();
        cat062::encode(&tracks[0], 0, 1, 1, &mut one);
        assert_eq!(records, 100 * one.len());
    }
}
