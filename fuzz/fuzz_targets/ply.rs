//! PLY in every encoding (ascii, binary LE/BE) and PlayCanvas's compressed layout.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = ttt_formats::ply::parse_ply(data, &mut |_| {});
});
