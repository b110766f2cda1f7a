//! Finds the line of a TOML key path (`route.waypoints[3]`, `network.roadways[1].section`) in a
//! scenario's source, so errors found after parsing can name the line as well as the field.

use toml::de::{DeTable, DeValue};

/// One step of a key path.
enum Step<'a> {
    Key(&'a str),
    Index(usize),
}

fn steps(path: &str) -> Vec<Step<'_>> {
    let mut out = Vec::new();
    for part in path.split('.') {
        let (key, mut rest) = match part.find('[') {
            Some(i) => (&part[..i], &part[i..]),
            None => (part, ""),
        };
        if !key.is_empty() {
            out.push(Step::Key(key));
        }
        while let Some(close) = rest.find(']') {
            if let Ok(i) = rest[1..close].parse() {
                out.push(Step::Index(i));
            }
            rest = &rest[close + 1..];
        }
    }
    out
}

/// 1-based line of byte offset `at` in `src`.
pub fn line_of(src: &str, at: usize) -> usize {
    src.as_bytes()[..at.min(src.len())]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

/// The line of the deepest existing key along `path`, and whether the whole path exists (a
/// field that took its default value is not in the file: the line is then its table's).
pub fn locate(src: &str, path: &str) -> Option<(usize, bool)> {
    let root = DeTable::parse(src).ok()?;
    let mut line = line_of(src, root.span().start);
    let root = DeValue::Table(root.into_inner());
    let mut value = &root;
    let mut found_all = true;
    for step in steps(path) {
        let next = match step {
            Step::Key(k) => value.get(k),
            Step::Index(i) => value.get(i),
        };
        let Some(next) = next else {
            found_all = false;
            break;
        };
        line = line_of(src, next.span().start);
        value = next.get_ref();
    }
    Some((line, found_all))
}

#[cfg(test)]
mod tests {
    use super::*;

    const SRC: &str = "seed = 1\n[route]\nspeed_mps = 3.0\nwaypoints = [\n  [0, 0, 0],\n  [10, 0, 0],\n]\n[[sensors.lidars]]\nname = \"a\"\n[[sensors.lidars]]\nname = \"b\"\n";

    #[test]
    fn finds_lines_of_keys_and_array_items() {
        assert_eq!(locate(SRC, "route.speed_mps"), Some((3, true)));
        assert_eq!(locate(SRC, "route.waypoints[1]"), Some((6, true)));
        assert_eq!(locate(SRC, "sensors.lidars[1].name"), Some((11, true)));
        // Missing key: the line of its table, flagged as not found.
        let (route_line, _) = locate(SRC, "route").unwrap();
        assert_eq!(
            locate(SRC, "route.max_yaw_rate_radps"),
            Some((route_line, false))
        );
    }
}
