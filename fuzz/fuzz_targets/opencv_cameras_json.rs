//! opencv_cameras.json (the official tttLRM layout).
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = ttt_datasets::cameras_json::parse_cameras_json(text, std::path::Path::new("opencv_cameras.json"));
    }
});
