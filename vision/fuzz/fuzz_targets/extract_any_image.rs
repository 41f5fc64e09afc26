//! Any bytes as a grey image (the first two give its size, up to 255 x 255
//! pixels; the rest its pixels, repeated to fill it) into both extractors,
//! twice each so the second search starts from the first's region of
//! interest: they must return, found or not, and never panic.
#![no_main]

use image::GrayImage;
use libfuzzer_sys::fuzz_target;
use uvs_vision::{
    BlockExtractor, BlockParams, FeatureExtractor, ParamGuard, TriangleTipExtractor,
    TriangleTipParams,
};

fuzz_target!(|data: &[u8]| {
    let [w, h, pixels @ ..] = data else {
        return;
    };
    let (w, h) = (u32::from(*w).max(1), u32::from(*h).max(1));
    let fill: Vec<u8> = if pixels.is_empty() {
        vec![0; (w * h) as usize]
    } else {
        pixels
            .iter()
            .copied()
            .cycle()
            .take((w * h) as usize)
            .collect()
    };
    let image = GrayImage::from_raw(w, h, fill).expect("w * h bytes");
    let mut triangles =
        TriangleTipExtractor::new(TriangleTipParams::default().check(()).expect("defaults"));
    let mut blocks = BlockExtractor::new(BlockParams::default().check(()).expect("defaults"));
    for _ in 0..2 {
        let _ = triangles.extract(&image);
        let _ = blocks.extract(&image);
    }
});
