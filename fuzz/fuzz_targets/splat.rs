//! antimatter15 .splat.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = ttt_formats::splat::parse_splat(data);
});
