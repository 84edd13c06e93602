//! Checkpoints: .safetensors, through the loader the CLI and the workbench use.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let path = ttt_fuzz::scratch_file("model.safetensors", data);
    let _ = ttt_model::StateDict::load(&path, &candle_core::Device::Cpu);
});
