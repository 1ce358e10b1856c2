//! Fuzzes the NIfTI-1/NIfTI-2 header parser on raw bytes: a header or an error,
//! never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let _ = sparsevol::core::io::nifti::parse_header(Path::new("fuzz.nii"), data);
});
