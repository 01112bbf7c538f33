//! Any octets as an ASTERIX datagram, a capture file and a TCP stream: decoding,
//! translation into plots (with a correction to apply) and re-encoding never panic, and
//! what is re-emitted decodes again into as many plots.
#![no_main]

use std::sync::OnceLock;

use gridlock::config::Config;
use gridlock::ingest::asterix::Translator;
use gridlock::domain::params::{BiasVector, Param};
use libfuzzer_sys::fuzz_target;

fn setup() -> &'static (Config, Translator, BiasVector) {
    static SETUP: OnceLock<(Config, Translator, BiasVector)> = OnceLock::new();
    SETUP.get_or_init(|| {
        let config = Config::from_toml(
            "[network]\nmaster = \"A\"\nframe = \"wgs84\"\n[[radar]]\nid = \"A\"\nsac = 25\nsic = 201\n\
             lat_deg = 45.0\nlon_deg = 16.0\nrange_sigma_m = 50.0\nazimuth_sigma_deg = 0.08\n",
        )
        .expect("config");
        let translator = Translator::new(&config);
        let mut bias = BiasVector::zeros();
        bias[Param::RangeOffset.slot()] = 250.0;
        bias[Param::AzimuthOffset.slot()] = 0.003;
        (config, translator, bias)
    })
}

fuzz_target!(|data: &[u8]| {
    let (config, translator, bias) = setup();
    let out = translator.decode(config, data, 1.7e9, Some(std::slice::from_ref(bias)));
    let again = translator.decode(config, &out.corrected, 1.7e9, None);
    assert_eq!(again.plots.len(), out.plots.len());
    let _ = gridlock::asterix::pcap::read(data);
});
