//! The small flat test network the unit and integration tests share: master `A` at the
//! origin, further radars every 90 km east, each with 50 m and 0.08° noise.

/// One radar of a test network.
pub struct TestRadar<'a> {
    pub id: &'a str,
    /// Extra `[[radar]]` keys, one per line (`sac = 25`, `sources = [...]`).
    pub extra: &'a str,
}

/// The TOML of a flat network of `radars` (the first is the master) with `network`
/// lines added to `[network]` (an origin, say) and `rest` appended (other sections).
pub fn network_toml(radars: &[TestRadar], network: &str, rest: &str) -> String {
    let master = radars.first().map_or("A", |r| r.id);
    let mut s = format!("[network]\nmaster = \"{master}\"\n{network}\n");
    for (i, r) in radars.iter().enumerate() {
        s += &format!(
            "[[radar]]\nid = \"{}\"\nx_m = {}.0\ny_m = 0.0\nrange_sigma_m = 50.0\nazimuth_sigma_deg = 0.08\n{}\n",
            r.id,
            i * 90_000,
            r.extra
        );
    }
    s + rest
}

/// A network of radar `A` alone, with `extra` keys.
pub fn one_radar(extra: &str) -> String {
    network_toml(&[TestRadar { id: "A", extra }], "", "")
}

/// Radars `ids` with no extra keys.
pub fn plain(ids: &[&'static str]) -> Vec<TestRadar<'static>> {
    ids.iter().map(|id| TestRadar { id, extra: "" }).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fixture_is_a_valid_network() {
        let c =
            crate::config::Config::from_toml(&network_toml(&plain(&["A", "B"]), "", "")).unwrap();
        assert_eq!(c.network.radars.len(), 2);
        assert_eq!(c.network.radars[1].site.origin.x, 90_000.0);
    }
}
