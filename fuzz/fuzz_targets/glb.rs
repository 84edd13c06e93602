//! glTF binary with KHR_gaussian_splatting.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = ttt_formats::glb::parse_glb(data);
});
