//! Model configs: JSON or the official YAML (the first byte picks which).
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let Some((&which, rest)) = data.split_first() else { return };
    let name = if which % 2 == 0 { "config.json" } else { "config.yaml" };
    let path = ttt_fuzz::scratch_file(name, rest);
    let _ = ttt_model::ModelConfig::from_file(&path);
});
