//! COLMAP cameras.bin, images.bin and points3D.bin (the first byte picks which).
#![no_main]
use std::path::Path;
use ttt_datasets::colmap::binary;
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let Some((&which, rest)) = data.split_first() else { return };
    let path = Path::new("fuzz.bin");
    match which % 3 {
        0 => drop(binary::parse_cameras(rest, path)),
        1 => drop(binary::parse_images(rest, path)),
        _ => drop(binary::parse_points(rest, path)),
    }
});
