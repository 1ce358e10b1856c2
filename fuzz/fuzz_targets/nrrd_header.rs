//! Fuzzes the NRRD header parser: any text must give a header or an error, never a
//! panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|text: &str| {
    let _ = sparsevol::core::io::nrrd::parse_header(Path::new("fuzz.nrrd"), text);
});
