//! Checkpoints: official PyTorch .pt (a zip of a pickle and tensor records).
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let path = ttt_fuzz::scratch_file("model.pt", data);
    let _ = ttt_model::StateDict::load(&path, &candle_core::Device::Cpu);
});
