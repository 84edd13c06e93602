//! Dataset images (PNG, JPEG; format guessed from the bytes), size and pixels.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let path = ttt_fuzz::scratch_file("image", data);
    if ttt_datasets::image_file::oriented_dimensions(&path).is_ok() {
        let _ = ttt_datasets::image_file::load_rgb(&path);
    }
});
