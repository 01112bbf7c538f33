//! Another system's CAT063 beside gridlock's estimates: each reported item in its own
//! units, and how far it is from gridlock's estimate in force, in those units and in
//! gridlock's sigmas. The API's `reported_by` and the report's table are made here.

use serde::Serialize;
use utoipa::ToSchema;

use super::Reported;
use crate::asterix::NM_M;
use crate::asterix::cat063::RangeBias;
use crate::registration::RadarEstimate;

/// Another system's latest CAT063 of a radar (`asterix.cat063_sources`), in its own
/// units, and how far it is from gridlock's estimate in force. Shown, never used.
#[derive(Debug, Serialize, ToSchema)]
pub(crate) struct ReportedBias {
    /// The sending system (I063/010).
    pub(crate) system_sac: u8,
    pub(crate) system_sic: u8,
    /// I063/030 as UNIX seconds; `null` when the record has none.
    pub(crate) time: Option<f64>,
    /// I063/060 CON: `operational`, `degraded`, `initialization` or `not_connected`.
    pub(crate) status: Option<&'static str>,
    /// I063/080, NM and the gain; `null` when not sent.
    pub(crate) ssr_range_bias_nm: Option<f64>,
    pub(crate) ssr_range_gain: Option<f64>,
    /// I063/081, degrees.
    pub(crate) ssr_azimuth_bias_deg: Option<f64>,
    /// I063/070, milliseconds.
    pub(crate) time_bias_ms: Option<f64>,
    /// I063/090-092.
    pub(crate) psr_range_bias_nm: Option<f64>,
    pub(crate) psr_range_gain: Option<f64>,
    pub(crate) psr_azimuth_bias_deg: Option<f64>,
    pub(crate) psr_elevation_bias_deg: Option<f64>,
    /// The reported SSR values minus gridlock's estimate in force.
    pub(crate) difference: ReportedDifference,
    /// The reported PSR values (I063/090-091) minus the estimate in force of the radar's
    /// primary channel (`ID/psr`); every field `null` without one.
    pub(crate) psr_difference: ReportedDifference,
}

/// Reported minus gridlock, in the other's units and in gridlock's sigmas; `null` where
/// either side has no value (gridlock: not estimated, or no estimate in force).
#[derive(Debug, Default, Serialize, ToSchema)]
pub(crate) struct ReportedDifference {
    pub(crate) range_bias_nm: Option<f64>,
    pub(crate) range_bias_sigmas: Option<f64>,
    pub(crate) range_gain: Option<f64>,
    pub(crate) range_gain_sigmas: Option<f64>,
    pub(crate) azimuth_bias_deg: Option<f64>,
    pub(crate) azimuth_bias_sigmas: Option<f64>,
    pub(crate) time_bias_ms: Option<f64>,
    pub(crate) time_bias_sigmas: Option<f64>,
}

/// Another system's CAT063 of a radar beside gridlock's estimates in force: `ssr`, the
/// radar's, and `psr`, its primary channel's (`[radar.psr]`), where there are.
pub(crate) fn reported(
    r: &Reported,
    ssr: Option<&RadarEstimate>,
    psr: Option<&RadarEstimate>,
) -> ReportedBias {
    let m = &r.message;
    ReportedBias {
        system_sac: m.system.0,
        system_sic: m.system.1,
        time: r.time_s,
        status: m.connection.map(|c| c.as_str()),
        ssr_range_bias_nm: m.ssr_range.map(|x| nm(x.bias_m)),
        ssr_range_gain: m.ssr_range.map(|x| x.gain),
        ssr_azimuth_bias_deg: m.ssr_azimuth_bias_deg,
        time_bias_ms: m.time_bias_s.map(|t| t * 1e3),
        psr_range_bias_nm: m.psr_range.map(|x| nm(x.bias_m)),
        psr_range_gain: m.psr_range.map(|x| x.gain),
        psr_azimuth_bias_deg: m.psr_azimuth_bias_deg,
        psr_elevation_bias_deg: m.psr_elevation_bias_deg,
        difference: ReportedDifference::of(
            Sensor {
                range: m.ssr_range,
                azimuth_bias_deg: m.ssr_azimuth_bias_deg,
                time_bias_s: m.time_bias_s,
            },
            ssr,
        ),
        psr_difference: ReportedDifference::of(
            Sensor {
                range: m.psr_range,
                azimuth_bias_deg: m.psr_azimuth_bias_deg,
                time_bias_s: None,
            },
            psr,
        ),
    }
}

fn nm(m: f64) -> f64 {
    m / NM_M
}

/// One sensor's items of a CAT063 record: the SSR's (I063/080, 081, 070) or the PSR's
/// (I063/090, 091).
struct Sensor {
    range: Option<RangeBias>,
    azimuth_bias_deg: Option<f64>,
    time_bias_s: Option<f64>,
}

impl ReportedDifference {
    /// `reported` minus gridlock's `estimate`, in the reported items' units and in
    /// gridlock's sigmas.
    fn of(reported: Sensor, estimate: Option<&RadarEstimate>) -> ReportedDifference {
        let (params, sigma) = match estimate {
            Some(e) => (e.params, e.sigma),
            None => Default::default(),
        };
        // Reported minus gridlock's value, in `unit`s of the reported item, and in sigmas.
        let apart = |theirs: Option<f64>, ours: Option<f64>, sigma: Option<f64>, unit: f64| {
            let d = theirs.zip(ours).map(|(t, o)| t - o / unit);
            (d, d.zip(sigma).map(|(d, s)| d * unit / s))
        };
        let (range_bias_nm, range_bias_sigmas) = apart(
            reported.range.map(|x| nm(x.bias_m)),
            params.range_offset_m,
            sigma.range_offset_m,
            NM_M,
        );
        let (range_gain, range_gain_sigmas) = apart(
            reported.range.map(|x| x.gain),
            params.range_gain,
            sigma.range_gain,
            1.0,
        );
        let (azimuth_bias_deg, azimuth_bias_sigmas) = apart(
            reported.azimuth_bias_deg,
            params.azimuth_offset_deg,
            sigma.azimuth_offset_deg,
            1.0,
        );
        let (time_bias_ms, time_bias_sigmas) = apart(
            reported.time_bias_s.map(|t| t * 1e3),
            params.time_offset_s,
            sigma.time_offset_s,
            1e-3,
        );
        ReportedDifference {
            range_bias_nm,
            range_bias_sigmas,
            range_gain,
            range_gain_sigmas,
            azimuth_bias_deg,
            azimuth_bias_sigmas,
            time_bias_ms,
            time_bias_sigmas,
        }
    }
}
