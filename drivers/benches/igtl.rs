//! OpenIGTLink codec throughput: encode and decode (CRC checked) of a 640x480 u8 IMAGE, and raw CRC-64 speed.
//! Figures are written down in BENCHMARKS.md ("OpenIGTLink codec").
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use marus_drivers::igtl::{
    Content, HEADER_BYTES, Header, IgtlTimestamp, ImageContent, Message, ScalarType, crc64,
};
use nalgebra::Matrix4;

fn image_message() -> Message {
    let pixels: Vec<u8> = (0..640 * 480).map(|i| (i * 7 % 251) as u8).collect();
    let mut world_from_ijk = Matrix4::identity();
    world_from_ijk[(0, 0)] = 0.1;
    world_from_ijk[(1, 1)] = 0.1;
    let image = ImageContent::new(ScalarType::U8, [640, 480, 1], &world_from_ijk, pixels);
    Message::new(
        "Image_Reference",
        IgtlTimestamp::from_secs_f64(1.7e9),
        Content::Image(image),
    )
}

fn codec(c: &mut Criterion) {
    let message = image_message();
    let encoded = message.encode().expect("valid image");
    let header = Header::decode(encoded[..HEADER_BYTES].try_into().expect("58 bytes")).expect("valid header");
    let body = &encoded[HEADER_BYTES..];

    let mut group = c.benchmark_group("igtl_image_640x480");
    group.throughput(Throughput::Bytes(encoded.len() as u64));
    let mut buffer = Vec::new();
    group.bench_function("encode", |b| {
        b.iter(|| message.encode_into(black_box(&mut buffer)).expect("encodes"));
    });
    group.bench_function("decode_crc_checked", |b| {
        b.iter(|| Message::decode(black_box(&header), black_box(body), true).expect("decodes"));
    });
    group.bench_function("decode_no_crc", |b| {
        b.iter(|| Message::decode(black_box(&header), black_box(body), false).expect("decodes"));
    });
    group.finish();

    let mut group = c.benchmark_group("igtl_crc64");
    group.throughput(Throughput::Bytes(body.len() as u64));
    group.bench_function("crc64_307kB", |b| b.iter(|| crc64(black_box(body))));
    group.finish();
}

criterion_group!(benches, codec);
criterion_main!(benches);
