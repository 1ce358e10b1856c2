//! Fuzzes the colormap readers (CSV control points, ParaView JSON, MRIcron/ImageJ
//! LUTs) and the table built from them: any bytes must give a colormap or an error,
//! never a panic, and every lookup of a built table must be finite.
#![no_main]

use libfuzzer_sys::fuzz_target;
use sparsevol::core::io::colormap;
use sparsevol::core::TransferFunction;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(points) = TransferFunction::parse_csv(&text, "fuzz.csv")
        && let Ok(tf) = TransferFunction::from_points(&points, 64)
    {
        let (lo, hi) = tf.domain();
        for v in [lo, hi, f32::MAX, f32::MIN, f32::NAN, 0.0] {
            assert!(tf.lookup(v).iter().all(|c| c.is_finite()));
            assert!(tf.max_alpha(v, hi).is_finite());
        }
    }
    let _ = colormap::parse_paraview_json(&text, "fuzz.json");
    let _ = colormap::parse_lut(data, "fuzz.lut");
});
