//! ASTERIX decoding speed on real traffic: the CAT048 blocks of the shipped capture
//! (128 records from seven radars), repeated to about 1 MB, decoded to records and
//! through the whole ingest path into plots. `cargo bench --bench asterix`; the same
//! file through asterix-decoder: `scripts/bench-asterix.sh`.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use gridlock::asterix::{self, Event, pcap};
use gridlock::config::Config;
use gridlock::ingest::asterix::Translator;

/// The capture's CAT048 blocks, back to back, repeated `copies` times.
pub fn cat048_stream(copies: usize) -> (Vec<u8>, usize) {
    let capture = pcap::read(include_bytes!("../tests/data/asterix/cat_034_048.pcap")).unwrap();
    let mut one = Vec::new();
    let mut records = 0;
    for d in &capture.datagrams {
        for block in asterix::blocks(&d.payload).map(Result::unwrap) {
            if block.category == 48 {
                let len = block.records.len() + 3;
                let start = block.records.as_ptr() as usize - d.payload.as_ptr() as usize - 3;
                one.extend_from_slice(&d.payload[start..start + len]);
                asterix::decode(&d.payload[start..start + len], |_| records += 1);
            }
        }
    }
    (one.repeat(copies), records * copies)
}

fn bench(c: &mut Criterion) {
    let (data, records) = cat048_stream(200);
    if let Ok(path) = std::env::var("GRIDLOCK_BENCH_DUMP") {
        std::fs::write(path, &data).unwrap();
    }
    let mut g = c.benchmark_group("cat048");
    g.throughput(Throughput::Elements(records as u64));
    g.bench_function(
        format!("decode {records} records, {} octets", data.len()),
        |b| {
            b.iter(|| {
                let mut n = 0;
                asterix::decode(&data, |e| n += matches!(e, Event::Record { .. }) as usize);
                assert_eq!(n, records);
            })
        },
    );
    let mut config = String::from("[network]\nmaster = \"R11\"\n");
    for sic in [11, 12, 13, 14, 201, 204, 205] {
        config += &format!(
            "[[radar]]\nid = \"R{sic}\"\nsac = 25\nsic = {sic}\nx_m = {sic}.0\ny_m = 0.0\n\
             range_sigma_m = 50.0\nazimuth_sigma_deg = 0.08\n"
        );
    }
    let config = Config::from_toml(&config).unwrap();
    let translator = Translator::new(&config);
    g.bench_function("to plots", |b| {
        b.iter(|| {
            let d = translator.decode(&config, &data, 1.7e9, None);
            assert_eq!(d.plots.len() + d.unused.len(), records);
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
