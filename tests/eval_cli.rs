//! `minenav eval` as a user runs it: JSON keys, and bad files give errors naming the line.

use std::path::Path;
use std::process::Command;

fn write(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn eval(args: &[&Path], json: bool) -> std::process::Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_minenav"));
    cmd.arg("eval").args(args);
    if json {
        cmd.arg("--json");
    }
    cmd.output().unwrap()
}

/// A right-angle turn: 11 poses east, then 11 north, 1 m apart, 1 s apart.
fn l_shape(offset_x: f64) -> String {
    let mut s = String::from("# t tx ty tz qx qy qz qw\n");
    for k in 0..22 {
        let (x, y) = if k <= 10 {
            (k as f64, 0.0)
        } else {
            (10.0, (k - 10) as f64)
        };
        s += &format!(
            "{}.000000000 {} {} 0 0 0 0 1\n",
            1_700_000_000 + k,
            x + offset_x,
            y
        );
    }
    s
}

#[test]
fn json_has_the_promised_keys_and_numbers() {
    let dir = tempfile::tempdir().unwrap();
    let truth = write(dir.path(), "truth.tum", &l_shape(0.0));
    let est = write(dir.path(), "est.tum", &l_shape(0.5));
    let out = eval(&[&truth, &est], true);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for key in [
        "ape_rmse_m",
        "ape_rmse_aligned_m",
        "ape_max_m",
        "rpe_1m_rmse_m",
        "rpe_10m_rmse_m",
        "start_end_m",
        "yaw_rmse_deg",
    ] {
        assert!(v[key].is_number(), "{key}: {v}");
    }
    assert!((v["ape_rmse_m"].as_f64().unwrap() - 0.5).abs() < 1e-12);
    assert!((v["ape_max_m"].as_f64().unwrap() - 0.5).abs() < 1e-12);
    assert!(v["ape_rmse_aligned_m"].as_f64().unwrap() < 1e-9);
    assert_eq!(v["pairs"], 22);
    assert_eq!(v["rpe_1m_pairs"], 21);
    assert_eq!(v["rpe_10m_pairs"], 2);
    assert!((v["distance_m"].as_f64().unwrap() - 21.0).abs() < 1e-12);
    assert!((v["duration_s"].as_f64().unwrap() - 21.0).abs() < 1e-12);
}

#[test]
fn table_says_which_ape_is_aligned() {
    let dir = tempfile::tempdir().unwrap();
    let truth = write(dir.path(), "truth.tum", &l_shape(0.0));
    let out = eval(&[&truth, &truth], false);
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("no alignment") && text.contains("SE(3) aligned"),
        "{text}"
    );
}

#[test]
fn bad_files_name_the_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let good = write(dir.path(), "good.tum", &l_shape(0.0));
    let mut truncated = l_shape(0.0);
    truncated.truncate(truncated.len() - 12); // cut into the last line (line 23)
    // Line 4 (after the header comment) is the pose at t = 1700000002 s: spoil its qx.
    let garbage: String = l_shape(0.0)
        .lines()
        .enumerate()
        .map(|(i, l)| {
            if i == 3 {
                l.replace(" 0 0 0 0 1", " 0 zero 0 0 1") + "\n"
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    let cases = [
        ("truncated.tum", truncated, "truncated.tum:23", "truncated"),
        ("garbage.tum", garbage, "garbage.tum:4", "field qx"),
        (
            "backwards.tum",
            l_shape(0.0) + "1700000005.0 0 0 0 0 0 0 1\n",
            "backwards.tum:24",
            "does not increase",
        ),
        ("empty.tum", String::new(), "empty.tum", "no poses"),
    ];
    for (name, text, place, what) in cases {
        let bad = write(dir.path(), name, &text);
        let out = eval(&[&good, &bad], true);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(place) && err.contains(what),
            "{name}: {err}"
        );
        assert!(!err.contains("panicked"), "{err}");
    }
    let out = eval(&[&good, &dir.path().join("missing.tum")], true);
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing.tum"));
}
