//! Fuzzes whole files (header and data) through `read_volume`: the first byte picks
//! the extension, the rest is the file. Loads are capped at 64 MiB so that a header
//! promising a huge volume is refused instead of exhausting the fuzzer's memory.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    static INIT: std::sync::Once = std::sync::Once::new();
    INIT.call_once(|| {
        // SAFETY: set once, before any other thread of this process reads the
        // environment.
        unsafe { std::env::set_var("SPARSEVOL_MAX_BYTES", "67108864") };
    });
    let Some((&pick, body)) = data.split_first() else {
        return;
    };
    let ext = ["nrrd", "nhdr", "mha", "mhd", "nii", "tif"][pick as usize % 6];
    let path = std::env::temp_dir().join(format!("sparsevol-fuzz-{}.{ext}", std::process::id()));
    if std::fs::write(&path, body).is_ok() {
        let _ = sparsevol::core::io::read_volume(&path);
    }
});
