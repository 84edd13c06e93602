//! COLMAP cameras.txt, images.txt and points3D.txt (the first byte picks which).
#![no_main]
use std::path::Path;
use ttt_datasets::colmap::text;
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let Some((&which, rest)) = data.split_first() else { return };
    let path = Path::new("fuzz.txt");
    match which % 3 {
        0 => drop(text::parse_cameras(rest, path)),
        1 => drop(text::parse_images(rest, path)),
        _ => drop(text::parse_points(rest, path)),
    }
});
