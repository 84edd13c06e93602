//! SPZ v2 to v4 (gzip, raw and ZSTD containers).
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = ttt_formats::spz::parse_spz(data);
});
