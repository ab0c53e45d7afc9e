//! Arbitrary bytes through the evt2 decoder: errors are fine, panics and hangs are not.
#![no_main]

use fresh_events::io::{Chunk, Format, ReadOptions, open_bytes};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let sensor = (data.len() % 3 == 0).then(|| fresh_events::SensorSize::new(640, 480));
    if let Ok(mut d) = open_bytes(data.to_vec(), Format::Evt2, &ReadOptions::with_sensor(sensor)) {
        let mut chunk = Chunk::default();
        let mut rounds = 0u32;
        while let Ok(true) = d.decode(1 + data.len() % 97, &mut chunk) {
            chunk.clear();
            rounds += 1;
            assert!(rounds < 10_000_000, "decoder does not terminate");
        }
    }
});
