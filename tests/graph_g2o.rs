//! g2o files: a round trip keeps every number, each kind of bad line is an error naming the file
//! and the line, and `minenav graph solve` prints the keys other tools read.

use minenav::g2o;
use minenav::graph::NodeId;
use std::path::Path;
use std::process::Command;

const GOOD: &str = "\
VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1
VERTEX_SE3:QUAT 1 1.0 0.1 -0.05 0 0 0.0998334 0.9950042
# a comment
VERTEX_SE3:QUAT 2 2.0 0.3 -0.1 0 0 0.1986693 0.9800666
EDGE_SE3:QUAT 0 1 1 0 0 0 0 0.0998334 0.9950042 100 0 0 0 0 0 100 0 0 0 0 100 0 0 0 25 0 0 25 0 25
EDGE_SE3:QUAT 1 2 1 0.1 0 0 0 0.0998334 0.9950042 100 1 0 0 0 0 100 0 0 0 0 100 0 0 0 25 0 0 25 0 25
EDGE_SE3:QUAT 0 2 2.1 0.2 0 0 0 0.1986693 0.9800666 50 0 0 0 0 0 50 0 0 0 0 50 0 0 0 10 0 0 10 0 10
";

fn data(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/posegraph")
        .join(name)
}

#[test]
fn round_trip_keeps_every_number() {
    let first = g2o::parse(GOOD, "good.g2o").unwrap();
    assert_eq!(first.graph.len(), 3);
    assert_eq!(first.edges.len(), 3);
    assert!(first.graph.is_fixed(NodeId(0)) && !first.graph.is_fixed(NodeId(1)));
    assert_eq!(first.edges[1].information[(0, 1)], 1.0);
    assert_eq!(first.edges[1].information[(1, 0)], 1.0);
    let text = g2o::to_string(&first);
    let second = g2o::parse(&text, "written.g2o").unwrap();
    assert_eq!(second.vertex_ids, first.vertex_ids);
    for n in 0..3 {
        let (a, b) = (
            first.graph.pose(NodeId(n)).unwrap(),
            second.graph.pose(NodeId(n)).unwrap(),
        );
        assert!((a.translation.vector - b.translation.vector).norm() == 0.0);
        assert!((a.rotation.coords - b.rotation.coords).norm() < 1e-15);
    }
    for (a, b) in first.edges.iter().zip(&second.edges) {
        assert_eq!((a.from, a.to, a.information), (b.from, b.to, b.information));
        assert!((a.t_from_to.rotation.coords - b.t_from_to.rotation.coords).norm() < 1e-15);
    }
    assert_eq!(
        g2o::to_string(&second),
        text,
        "a second write is byte for byte the first"
    );
    assert!(text.contains("FIX 0"));
}

#[test]
fn real_file_round_trips_with_the_same_error() {
    let first = g2o::read(&data("parking-garage.g2o")).unwrap();
    let second = g2o::parse(&g2o::to_string(&first), "written").unwrap();
    assert_eq!(first.graph.len(), 1661);
    assert_eq!(first.edges.len(), 6275);
    let (a, b) = (first.graph.error(), second.graph.error());
    assert!((a - b).abs() <= 1e-9 * a, "{a} vs {b}");
}

fn expect_error(text: &str, wants: &[&str]) {
    let err = match g2o::parse(text, "bad.g2o") {
        Ok(_) => panic!("accepted a bad file:\n{text}"),
        Err(e) => format!("{e:#}"),
    };
    for w in wants {
        assert!(err.contains(w), "error «{err}» should mention «{w}»");
    }
}

#[test]
fn each_kind_of_bad_line_names_the_file_and_line() {
    let mut lines: Vec<String> = GOOD.lines().map(String::from).collect();
    let with = |k: usize, line: &str| {
        let mut l = lines.clone();
        l[k] = line.to_string();
        l.join("\n")
    };
    expect_error(
        &with(2, "VERTEX_SE2 3 0 0 0"),
        &["bad.g2o:3", "unknown tag 'VERTEX_SE2'"],
    );
    expect_error(
        &with(1, "VERTEX_SE3:QUAT 1 NaN 0 0 0 0 0 1"),
        &["bad.g2o:2", "not finite"],
    );
    expect_error(
        &with(1, "VERTEX_SE3:QUAT 1 0 0 0 0 0 0.5 0.5"),
        &["bad.g2o:2", "norm"],
    );
    expect_error(
        &with(
            4,
            "EDGE_SE3:QUAT 0 1 1 0 0 0 0 0 2 100 0 0 0 0 0 100 0 0 0 0 100 0 0 0 25 0 0 25 0 25",
        ),
        &["bad.g2o:5", "norm"],
    );
    expect_error(
        &with(
            5,
            "EDGE_SE3:QUAT 1 7 1 0 0 0 0 0 1 100 0 0 0 0 0 100 0 0 0 0 100 0 0 0 25 0 0 25 0 25",
        ),
        &["bad.g2o:6", "vertex 7 is not defined"],
    );
    expect_error(
        &with(
            5,
            "EDGE_SE3:QUAT 1 2 1 0 0 0 0 0 1 100 0 0 0 0 0 100 0 0 0 0 -100 0 0 0 25 0 0 25 0 25",
        ),
        &["bad.g2o:6", "not positive definite"],
    );
    expect_error(
        &with(
            5,
            "EDGE_SE3:QUAT 1 2 1 0 0 0 0 0 1 100 0 0 0 0 0 100 0 0 0 0 100 0 0 0 25 0 0 25 0",
        ),
        &["bad.g2o:6", "28 numbers"],
    );
    expect_error(
        &with(1, "VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1"),
        &["bad.g2o:2", "vertex 0 defined twice"],
    );
    lines.push("FIX 12".into());
    expect_error(&lines.join("\n"), &["bad.g2o:8", "FIX", "12"]);
    expect_error("", &["no VERTEX_SE3:QUAT"]);
}

#[test]
fn cli_prints_gtsam_convention_errors_and_writes_the_result() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.g2o");
    let run = Command::new(env!("CARGO_BIN_EXE_minenav"))
        .args(["graph", "solve"])
        .arg(data("tinyGrid3D.g2o"))
        .arg("-o")
        .arg(&out)
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let j: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    let initial = j["initial_error"].as_f64().unwrap();
    let fin = j["final_error"].as_f64().unwrap();
    assert!((initial - 143.32).abs() < 0.01, "{j}");
    assert!(fin <= 9.3139 * 1.001, "{j}");
    assert!(j["iterations"].as_u64().unwrap() >= 1 && j["seconds"].as_f64().unwrap() > 0.0);
    // The written graph is at the optimum: solving it again starts at the final error.
    let again = g2o::read(&out).unwrap();
    assert!((again.graph.error() - fin).abs() <= 1e-6 * fin);

    let chordal = Command::new(env!("CARGO_BIN_EXE_minenav"))
        .args(["graph", "solve", "--init", "chordal"])
        .arg(data("tinyGrid3D.g2o"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&chordal.stdout);
    assert!(
        chordal.status.success() && text.contains("final error"),
        "{text}"
    );

    let bad = dir.path().join("bad.g2o");
    std::fs::write(&bad, "VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\nEDGE_SE3:QUAT 0 3\n").unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_minenav"))
        .args(["graph", "solve"])
        .arg(&bad)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success() && err.contains("bad.g2o:2"), "{err}");
}

#[test]
fn cli_incremental_feeds_vertices_one_at_a_time_and_reaches_the_batch_error() {
    let run = Command::new(env!("CARGO_BIN_EXE_minenav"))
        .args(["graph", "solve", "--incremental", "--json"])
        .arg(data("smallGrid3D.g2o"))
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let j: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    for key in [
        "updates",
        "median_update_ms",
        "p99_update_ms",
        "max_update_ms",
        "final_error",
        "seconds",
    ] {
        assert!(j[key].is_number(), "{key} missing: {j}");
    }
    assert_eq!(j["updates"].as_u64(), Some(125));
    assert_eq!(j["failed_updates"].as_u64(), Some(0));
    let (median, p99, max) = (
        j["median_update_ms"].as_f64().unwrap(),
        j["p99_update_ms"].as_f64().unwrap(),
        j["max_update_ms"].as_f64().unwrap(),
    );
    assert!(median <= p99 && p99 <= max, "{j}");
    // GTSAM's batch optimum of this file is 517.9253 (SOURCES.md); one Gauss-Newton step per
    // vertex gets within a few per cent of it.
    let fin = j["final_error"].as_f64().unwrap();
    assert!(fin.is_finite() && fin < 517.9253 * 1.05, "{j}");
}

/// Edge 0→1 with a negative translation weight: indefinite.
const INDEFINITE: &str = "\
VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1
VERTEX_SE3:QUAT 1 1.0 0 0 0 0 0 1
EDGE_SE3:QUAT 0 1 1 0 0 0 0 0 1 100 0 0 0 0 0 -4 0 0 0 0 100 0 0 0 25 0 0 25 0 25
";

#[test]
fn an_indefinite_information_matrix_is_refused_with_the_repair_named_or_repaired_on_request() {
    let err = match g2o::parse(INDEFINITE, "ind.g2o") {
        Ok(_) => panic!("accepted an indefinite matrix"),
        Err(e) => format!("{e:#}"),
    };
    assert!(
        err.contains("ind.g2o:3") && err.contains("--repair-information"),
        "{err}"
    );
    let near = g2o::parse_with(INDEFINITE, "ind.g2o", g2o::Repair::Nearest).unwrap();
    let m = near.edges[0].information;
    assert!(m.cholesky().is_some());
    // Only the negative eigenvalue moved (to 1e-6 of the largest).
    assert!(
        (m[(1, 1)] - 1e-4).abs() < 1e-12 && (m[(0, 0)] - 100.0).abs() < 1e-12,
        "{m}"
    );
    let iso = g2o::parse_with(INDEFINITE, "ind.g2o", g2o::Repair::Isotropic);
    let e = format!(
        "{:#}",
        iso.err().expect("the translation block is indefinite too")
    );
    assert!(e.contains("translation"), "{e}");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ind.g2o");
    std::fs::write(&path, INDEFINITE).unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_minenav"))
        .args([
            "graph",
            "solve",
            "--repair-information",
            "nearest",
            "--json",
        ])
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
}

#[test]
fn isotropic_repair_uses_se_sync_weights() {
    // Rotation block with a negative cross term large enough to make the whole matrix
    // indefinite while each block alone is PD.
    let text = "\
VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1
VERTEX_SE3:QUAT 1 1.0 0 0 0 0 0 1
EDGE_SE3:QUAT 0 1 1 0 0 0 0 0 1 4 0 0 9 0 0 4 0 0 0 0 4 0 0 0 16 0 0 16 0 16
";
    let g = g2o::parse_with(text, "cross.g2o", g2o::Repair::Isotropic).unwrap();
    let m = g.edges[0].information;
    // 3 / tr(diag(1/4, 1/4, 1/4)) = 4; 3 / tr(diag(1/16, 1/16, 1/16)) = 16.
    let want =
        nalgebra::Matrix6::from_diagonal(&nalgebra::Vector6::new(4.0, 4.0, 4.0, 16.0, 16.0, 16.0));
    assert!((m - want).norm() < 1e-12, "{m}");
}
