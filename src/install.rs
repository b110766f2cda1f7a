//! `minenav install --prefix DIR`: lays out what a vehicle needs (docs/architecture.md,
//! "Deployment"): the running binary, the systemd unit, the sysusers.d and tmpfiles.d files,
//! the iceoryx2 config both the daemon and its consumers read, and a config to edit.
//! `--prefix /` installs into the live system; any other prefix builds a tree to copy or to
//! package. Existing config files are kept (an operator's edits are never overwritten).

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct InstallArgs {
    /// Root of the installation ("/" for this machine).
    #[arg(long)]
    pub prefix: PathBuf,
}

const UNIT: &str = include_str!("../systemd/minenav.service");
const SYSUSERS: &str = include_str!("../systemd/minenav.sysusers");
const TMPFILES: &str = include_str!("../systemd/minenav.tmpfiles");
const ICEORYX2: &str = include_str!("../systemd/iceoryx2.toml");
const CONSUMER: &str = include_str!("../systemd/minenav-consumer.example.service");
const CONFIG: &str = include_str!("../config.toml");

/// Files laid out under the prefix: (path, contents, mode, keep an existing one).
fn files() -> Vec<(&'static str, String, u32, bool)> {
    // The shipped config, pointed at the installed iceoryx2 config.
    let config = CONFIG.replacen(
        "[daemon]\n",
        "[daemon]\niceoryx2_config = \"/etc/minenav/iceoryx2.toml\"\n",
        1,
    );
    vec![
        (
            "etc/systemd/system/minenav.service",
            UNIT.into(),
            0o644,
            false,
        ),
        ("etc/sysusers.d/minenav.conf", SYSUSERS.into(), 0o644, false),
        ("etc/tmpfiles.d/minenav.conf", TMPFILES.into(), 0o644, false),
        ("etc/minenav/iceoryx2.toml", ICEORYX2.into(), 0o644, true),
        ("etc/minenav/config.toml", config, 0o640, true),
        (
            "usr/local/share/doc/minenav/minenav-consumer.example.service",
            CONSUMER.into(),
            0o644,
            false,
        ),
    ]
}

fn write_file(path: &Path, text: &[u8], mode: u32) -> Result<()> {
    use std::os::unix::fs::PermissionsExt;
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    let tmp = path.with_extension("minenav-new");
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::set_permissions(&tmp, std::fs::Permissions::from_mode(mode))
        .with_context(|| format!("chmod {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("installing {}", path.display()))
}

pub fn run(args: &InstallArgs) -> Result<()> {
    let root = &args.prefix;
    let exe = std::env::current_exe().context("finding the running binary")?;
    let bin = root.join("usr/local/bin/minenav");
    let bytes = std::fs::read(&exe).with_context(|| format!("reading {}", exe.display()))?;
    write_file(&bin, &bytes, 0o755)?;
    println!("{}", bin.display());
    for (rel, text, mode, keep) in files() {
        let path = root.join(rel);
        if keep && path.exists() {
            println!("{} (kept: it exists)", path.display());
            continue;
        }
        write_file(&path, text.as_bytes(), mode)?;
        println!("{}", path.display());
    }
    let live = root == Path::new("/");
    println!(
        "next: {}systemd-sysusers && systemd-tmpfiles --create && systemctl daemon-reload && \
         systemctl enable --now minenav (set the devices in /etc/minenav/config.toml first)",
        if live { "" } else { "on the target, " }
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lays_out_the_tree_and_keeps_an_edited_config() {
        let dir = tempfile::tempdir().unwrap();
        let args = InstallArgs {
            prefix: dir.path().to_path_buf(),
        };
        run(&args).unwrap();
        for (rel, ..) in files() {
            assert!(dir.path().join(rel).is_file(), "{rel}");
        }
        assert!(dir.path().join("usr/local/bin/minenav").is_file());
        let cfg = dir.path().join("etc/minenav/config.toml");
        let text = std::fs::read_to_string(&cfg).unwrap();
        assert!(text.contains("iceoryx2_config = \"/etc/minenav/iceoryx2.toml\""));
        crate::config::Config::from_toml_str(&text, "installed").expect("a valid config");
        std::fs::write(&cfg, "# edited\n").unwrap();
        run(&args).unwrap();
        assert_eq!(std::fs::read_to_string(&cfg).unwrap(), "# edited\n");
    }
}
