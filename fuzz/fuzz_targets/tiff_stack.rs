//! Fuzzes whole TIFF stacks (directories, ImageJ descriptions, strips) through the
//! TIFF reader, with loads capped at 64 MiB.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    static INIT: std::sync::Once = std::sync::Once::new();
    INIT.call_once(|| {
        // SAFETY: set once, before any other thread of this process reads the
        // environment.
        unsafe { std::env::set_var("SPARSEVOL_MAX_BYTES", "67108864") };
    });
    let path = std::env::temp_dir().join(format!("sparsevol-fuzz-{}.tif", std::process::id()));
    if std::fs::write(&path, data).is_ok() {
        let _ = sparsevol::core::io::tiff::read(&path);
    }
});
