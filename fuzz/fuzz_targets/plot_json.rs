//! Any octets as a plot, a reference and an NDJSON body: the parser answers every input
//! with a plot or a named error, never a panic; an accepted plot survives a round trip.
#![no_main]

use std::sync::OnceLock;

use gridlock::config::Config;
use gridlock::ingest::Parser;
use libfuzzer_sys::fuzz_target;

fn setup() -> &'static (Config, Parser) {
    static SETUP: OnceLock<(Config, Parser)> = OnceLock::new();
    SETUP.get_or_init(|| {
        let config = Config::from_toml(
            "[network]\nmaster = \"A\"\n[[radar]]\nid = \"A\"\nx_m = 0.0\ny_m = 0.0\n\
             range_sigma_m = 50.0\nazimuth_sigma_deg = 0.08\n",
        )
        .expect("config");
        let parser = Parser::new(&config);
        (config, parser)
    })
}

fuzz_target!(|data: &[u8]| {
    let (config, parser) = setup();
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    for line in text.lines() {
        if let Ok(plot) = parser.plot(line) {
            let again = parser.plot(&plot.to_json(config)).expect("round trip");
            assert_eq!(again.radar, plot.radar);
            assert_eq!(again.time_s, plot.time_s);
        }
        let _ = parser.reference(line);
    }
    if let Ok(v) = serde_json::from_str::<serde_json::Value>(text)
        && let Some(items) = v.as_array()
    {
        for item in items {
            let _ = parser.plot_value(item);
        }
    }
});
