//! `forward --inputs`: a safetensors file of cameras and images.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let path = ttt_fuzz::scratch_file("inputs.safetensors", data);
    let _ = ttt_model::io::read_forward_inputs(&path, &candle_core::Device::Cpu);
});
