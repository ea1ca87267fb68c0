//! The Marvelmind decoder on the real capture (tests/data/marvelmind/hedge-stream-2016.bin)
//! repeated to at least 1 MiB, against the CRC alone over the same bytes: the CRC is the floor
//! every frame pays, so the ratio shows what parsing and resynchronising add.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use std::hint::black_box;
use std::path::Path;

use yardmaster::ultrasonic::codec::{Decoder, crc16_modbus};

/// The least stream length measured.
const STREAM_LEN_MIN: usize = 1 << 20;

fn stream() -> Vec<u8> {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/marvelmind/hedge-stream-2016.bin");
    let capture = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let copies = STREAM_LEN_MIN.div_ceil(capture.len());
    capture.repeat(copies)
}

fn marvelmind_decode(c: &mut Criterion) {
    let bytes = stream();
    let mut group = c.benchmark_group("marvelmind/capture-x1MiB");
    group.throughput(Throughput::Bytes(bytes.len() as u64));
    group.bench_function("decode", |b| {
        b.iter(|| {
            let mut decoder = Decoder::new();
            decoder.push(black_box(&bytes));
            decoder.finish();
            let mut frames = 0_u64;
            while let Some(frame) = decoder.next_frame() {
                black_box(&frame);
                frames += 1;
            }
            frames
        })
    });
    group.bench_function("crc16_modbus", |b| {
        b.iter(|| crc16_modbus(black_box(&bytes)))
    });
    group.finish();
}

criterion_group!(benches, marvelmind_decode);
criterion_main!(benches);
