//! transforms.json (instant-ngp, nerfstudio, Blender), through the reader users reach.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let path = ttt_fuzz::scratch_file("transforms.json", data);
    let _ = ttt_datasets::transforms::read(&path);
});
