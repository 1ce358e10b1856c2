//! `sparsevol calibrate` and the cost-model flags end to end: the coefficients file is
//! written and read back, and explicit `--efficiency` / `--min-extent` select the seed's
//! rule. `calibrate` needs a Vulkan device (lavapipe in CI) and fails clearly without one.

use std::process::Command;

fn sparsevol(args: &[&str], config: &std::path::Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_sparsevol"))
        .args(args)
        .env("XDG_CONFIG_HOME", config)
        .env_remove("SPARSEVOL_COST")
        .output()
        .expect("run sparsevol")
}

fn json(out: &std::process::Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON on stdout")
}

/// Runs `bench ARGS --json FILE` in a fresh config directory named after `tag`; the
/// file's JSON, the run, and the directory (for the caller to remove).
fn bench_json(
    tag: &str,
    args: &[&str],
) -> (serde_json::Value, std::process::Output, std::path::PathBuf) {
    let dir = std::env::temp_dir().join(format!("sv-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("bench.json");
    let mut all = vec!["bench"];
    all.extend_from_slice(args);
    all.extend(["--json", out.to_str().unwrap()]);
    let run = sparsevol(&all, &dir);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let v = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    (v, run, dir)
}

#[test]
fn calibrate_writes_coefficients_that_stats_uses() {
    let dir = std::env::temp_dir().join(format!("sv-calibrate-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let v = json(&sparsevol(
        &["calibrate", "--size", "17", "--frames", "1"],
        &dir,
    ));
    let samples = v["samples"].as_array().unwrap();
    // Seven brick sets, each at two slice counts and a half-size image.
    assert_eq!(samples.len(), 21);
    // The half-size frame (third of each set) keeps its full-size twin's polygons and
    // halves the outline pixels: what separates the two terms.
    for set in samples.chunks(3) {
        let (full, half) = (&set[1]["sample"], &set[2]["sample"]);
        assert_eq!(full["polygons"], half["polygons"], "{set:?}");
        let ratio = half["edges"].as_f64().unwrap() / full["edges"].as_f64().unwrap();
        assert!((ratio - 0.5).abs() < 0.01, "outline ratio {ratio}: {set:?}");
    }
    let bricks: std::collections::BTreeSet<u64> = samples
        .iter()
        .map(|s| s["sample"]["bricks"].as_u64().unwrap())
        .collect();
    assert!(bricks.len() >= 3, "brick counts do not vary: {bricks:?}");
    let model = &v["model"];
    for c in ["c_brick", "c_poly", "c_frag"] {
        let x = model[c].as_f64().unwrap();
        assert!(x.is_finite() && x >= 0.0, "{c} = {x}");
    }
    let file = dir.join("sparsevol").join("cost.json");
    let stored: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
    assert_eq!(stored[0]["device"], model["device"]);
    // `stats` picks the stored model up (no --cost-device: the file's first entry).
    let s = json(&sparsevol(
        &["stats", "--dataset", "molecule", "--scale", "0.2", "--json"],
        &dir,
    ));
    assert_eq!(s["cost_model"]["device"], model["device"]);
    assert!(s["predicted_frame_ms"].as_f64().unwrap() >= 0.0);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn explicit_seed_flags_select_the_seed_rule() {
    let dir = std::env::temp_dir().join(format!("sv-seedrule-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let base = ["stats", "--dataset", "molecule", "--scale", "0.3", "--json"];
    let run = |extra: &[&str]| {
        let mut a: Vec<&str> = base.to_vec();
        a.extend(extra);
        json(&sparsevol(&a, &dir))
    };
    let cost = run(&[]);
    let seed = run(&["--efficiency", "0.85"]);
    let seed_m = run(&["--min-extent", "8"]);
    let both = run(&["--efficiency", "0.85", "--min-extent", "8"]);
    // The seed's rule never merges; the cost model's post-pass reports its merges.
    assert_eq!(seed["amr"]["merges"], 0);
    for k in ["bricks", "covered_cells"] {
        assert_eq!(seed[k], both[k], "{k}");
        assert_eq!(seed_m[k], both[k], "{k}");
    }
    assert_ne!(
        (cost["bricks"].clone(), cost["covered_cells"].clone()),
        (seed["bricks"].clone(), seed["covered_cells"].clone()),
        "cost model and seed rule gave the same bricking: the test cannot tell them apart"
    );
    for v in [&cost, &seed] {
        assert_eq!(v["uncovered_relevant_cells"], 0);
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// `bench --json` states the model's inputs with each row, so the model can be refitted
/// on real rows: its prediction is the file's coefficients applied to them. No frames
/// (`--frames 0`), so no device is needed.
#[test]
fn bench_rows_state_the_inputs_of_their_prediction() {
    let (v, _, dir) = bench_json(
        "benchterms",
        &[
            "--datasets",
            "molecule",
            "--scale",
            "0.3",
            "--methods",
            "full,octree:16,amr",
            "--repeat",
            "1",
            "--edits",
            "2",
            "--frames",
            "0",
        ],
    );
    let m = &v["cost_model"];
    let c = |k: &str| m[k].as_f64().unwrap();
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 3);
    for r in rows {
        let f = |k: &str| r[k].as_f64().unwrap_or_else(|| panic!("{k} missing"));
        let (fragments, edges) = (f("predicted_fragments"), f("predicted_edge_pixels"));
        assert!(fragments > 0.0 && edges > 0.0, "{r}");
        let want = c("c_brick") * f("bricks")
            + c("c_poly") * r["slice"]["polygons"].as_f64().unwrap()
            + c("c_frag") * fragments
            + c("c_edge") * edges;
        let got = f("predicted_frame_ms");
        assert!(
            (got - want).abs() <= 1e-9 * want.max(1.0),
            "{got} vs {want}"
        );
    }
    // The full volume's fragments exceed any bricking's (it covers every cell).
    let frag = |i: usize| rows[i]["predicted_fragments"].as_f64().unwrap();
    assert!(frag(0) > frag(1) && frag(0) > frag(2));
    std::fs::remove_dir_all(&dir).ok();
}

/// `bench` draws every strategy's frames interleaved, round by round, and states each
/// round's time: a row's frame is the median of its rounds, and its ratio to the full
/// volume's frame the median of the rounds' ratios (the full volume's own is 1).
/// Needs a Vulkan device (lavapipe: `mesa-vulkan-drivers`).
#[test]
fn bench_frames_are_interleaved_rounds_compared_with_the_full_volume() {
    let (v, run, dir) = bench_json(
        "benchframes",
        &[
            "--datasets",
            "molecule",
            "--scale",
            "0.25",
            "--methods",
            "amr,full,octree:16",
            "--repeat",
            "1",
            "--edits",
            "1",
            "--frames",
            "4",
        ],
    );
    let stdout = String::from_utf8_lossy(&run.stdout);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        !stderr.contains("no frame times"),
        "this test needs a Vulkan device (lavapipe: mesa-vulkan-drivers): {stderr}"
    );
    let rows = v["rows"].as_array().unwrap();
    let rounds = |r: &serde_json::Value| -> Vec<f64> {
        let t: Vec<f64> = r["frame_rounds_ms"]
            .as_array()
            .unwrap_or_else(|| panic!("no rounds: {r}"))
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        assert_eq!(t.len(), 4, "{r}");
        assert!(t.iter().all(|&x| x > 0.0), "{r}");
        t
    };
    // The upper median of an even count, as the CLI's.
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let full = rounds(&rows[1]);
    assert_eq!(rows[1]["strategy"], "full");
    let mut line = Vec::new();
    for r in rows {
        // Peaks of the row's own CPU work and of the data set's frames.
        assert!(r["peak_rss_mib"].as_f64().unwrap() > 0.0, "{r}");
        assert!(r["frames_peak_rss_mib"].as_f64().unwrap() > 0.0, "{r}");
        let t = rounds(r);
        assert_eq!(r["frame_ms"].as_f64().unwrap(), median(t.clone()), "{r}");
        let want = median(t.iter().zip(&full).map(|(a, b)| a / b).collect());
        let got = r["frame_vs_full"].as_f64().unwrap();
        assert!((got - want).abs() <= 1e-12, "{got} vs {want}");
        if r["strategy"] == "full" {
            assert_eq!(got, 1.0);
        } else {
            line.push(format!("{} {got:.3}", r["strategy"].as_str().unwrap()));
        }
    }
    let want = format!(
        "molecule: frame / full volume's frame, median over 4 interleaved rounds: {}",
        line.join(", ")
    );
    assert!(stdout.contains(&want), "{want}\n{stdout}");
    std::fs::remove_dir_all(&dir).ok();
}
