//! Same seed, same bytes; another seed, other noise.

mod sim_support;

use sim_support::*;

#[test]
fn same_seed_gives_the_same_log_bytes() {
    let text = builtin("short-corridor");
    let (_, a) = run_text(text, "sim-det-a", true);
    let (_, b) = run_text(text, "sim-det-b", true);
    // (config.toml's header names the scenario source, which differs here by design.)
    for f in ["sensors.mcap", "truth.tum"] {
        let (x, y) = (
            std::fs::read(a.dir.join(f)).unwrap(),
            std::fs::read(b.dir.join(f)).unwrap(),
        );
        assert!(x == y, "{f} differs between two runs of the same seed");
    }
    let other = text.replace("seed = 7", "seed = 8");
    let (_, c) = run_text(&other, "sim-det-c", true);
    assert_ne!(
        std::fs::read(a.dir.join("sensors.mcap")).unwrap(),
        std::fs::read(c.dir.join("sensors.mcap")).unwrap()
    );
    // The truth does not depend on the seed.
    assert_eq!(
        std::fs::read(a.dir.join("truth.tum")).unwrap(),
        std::fs::read(c.dir.join("truth.tum")).unwrap()
    );
}
