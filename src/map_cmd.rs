//! `minenav map info OUT` and `minenav map export OUT -o DIR [--format …] [--voxel M]
//! [--frame enu|wgs84]`: the map of a replay's output directory, rebuilt from the inputs the
//! replay kept there (`map_files::MapInputs`), without the log; or of a daemon's state
//! directory (`DIR/map`, docs/formats.md "The map on disk") with `--config`, its saved inputs
//! run through the config's backend. `minenav map update EARLIER LATER -o OUT`: the earlier
//! map extended by a later mapping drive, the parts the later drive re-surveyed replaced
//! (`map::update`).

use crate::earth::EnuFrame;
use crate::map::{GlobalMap, MapFormat, MapSummary};
use crate::map_files::{self, Frame, MapInputs, MapScene, RunMap};
use anyhow::{Context, Result};
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct MapArgs {
    #[command(subcommand)]
    pub command: MapCommand,
}

#[derive(clap::Subcommand, Debug)]
pub enum MapCommand {
    /// Extent, points, keyframes, targets, length driven and time span of a run's map.
    Info {
        /// A `minenav replay` output directory, or the daemon's state directory.
        run: PathBuf,
        /// With a state directory: the daemon's config (origin, backend, targets, voxel).
        #[arg(long)]
        config: Option<PathBuf>,
        /// One JSON object instead of text.
        #[arg(long)]
        json: bool,
        /// Also measure doubled walls: where two passes saw a surface, their offset.
        #[arg(long)]
        revisits: bool,
        /// Cell edge of the revisit measure, m.
        #[arg(long, default_value_t = 0.5)]
        revisit_cell_m: f64,
        /// Keyframes farther apart in time than this are different passes, s.
        #[arg(long, default_value_t = 60.0)]
        revisit_gap_s: f64,
    },
    /// Writes a run's map as PCD, LAS, PLY, GeoJSON, PNG or SVG.
    Export {
        /// A `minenav replay` output directory, or the daemon's state directory.
        run: PathBuf,
        /// With a state directory: the daemon's config (origin, backend, targets, voxel).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Directory the files go into.
        #[arg(short = 'o', long = "output")]
        output: PathBuf,
        /// Comma-separated: pcd, las, laz, ply, geojson, png, svg (default: the replay's set
        /// without laz).
        #[arg(long, value_delimiter = ',', value_parser = MapFormat::parse)]
        format: Vec<MapFormat>,
        /// Voxel edge, m (default: the run's `[map] voxel_m`).
        #[arg(long)]
        voxel: Option<f64>,
        /// Coordinates of the LAS file: enu (G, m) or wgs84 (lon°, lat°, h m).
        #[arg(long, value_enum, default_value = "enu")]
        frame: Frame,
        /// Longest side of the picture, px.
        #[arg(long, default_value_t = 2000)]
        picture_px: u32,
    },
    /// Extends a saved map by a later mapping drive in the same frame: where the later drive
    /// came as close as the earlier one, its view replaces the earlier one's. Writes a map
    /// directory (as a replay's) that `map info|export` and `replay --localize` read.
    Update {
        /// The saved map: a `minenav replay` output directory, or a daemon's state directory.
        earlier: PathBuf,
        /// The later drive's map (the same kinds), in the same [origin].
        later: PathBuf,
        /// With a state directory: the daemon's config (origin, backend, targets, voxel).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Directory the updated map goes into.
        #[arg(short = 'o', long = "output")]
        output: PathBuf,
        /// An earlier point is replaced when the later drive passed within its measured
        /// distance plus this, m (default: a keyframe's spacing, 1 m: two drives along one
        /// roadway pass each surface within a keyframe of each other).
        #[arg(long, default_value_t = 1.0)]
        margin_m: f64,
    },
}

pub fn run(args: &MapArgs) -> Result<()> {
    match &args.command {
        MapCommand::Info {
            run,
            config,
            json,
            revisits,
            revisit_cell_m,
            revisit_gap_s,
        } => {
            let revisits = revisits.then_some((*revisit_cell_m, *revisit_gap_s));
            info(run, config.as_deref(), *json, revisits)
        }
        MapCommand::Export {
            run,
            config,
            output,
            format,
            voxel,
            frame,
            picture_px,
        } => export(
            run,
            config.as_deref(),
            output,
            format,
            *voxel,
            *frame,
            *picture_px,
        ),
        MapCommand::Update {
            earlier,
            later,
            config,
            output,
            margin_m,
        } => update(earlier, later, config.as_deref(), output, *margin_m),
    }
}

/// A run's map inputs: a replay's output directory, or a state directory with its config.
fn read_run(run: &std::path::Path, config: Option<&std::path::Path>) -> Result<RunMap> {
    use crate::runtime::map_store::run_map;
    match (run_map::map_dir(run), config) {
        (Some(_), Some(c)) => run_map::load(run, &crate::config::Config::load(c)?),
        (Some(_), None) => anyhow::bail!(
            "{} holds a daemon's saved map: give the daemon's config with --config",
            run.display()
        ),
        (None, _) => MapInputs::load(run),
    }
}

/// A run's map built at `voxel` (default: the run's), and the seconds the merge took.
fn load(
    run: &std::path::Path,
    config: Option<&std::path::Path>,
    voxel: Option<f64>,
) -> Result<(RunMap, GlobalMap, f64)> {
    let mut r = read_run(run, config)?;
    let (clouds, poses) = (std::mem::take(&mut r.clouds), std::mem::take(&mut r.poses));
    let inputs = &r.inputs;
    let voxel = voxel.unwrap_or(inputs.voxel_m);
    let started = Instant::now();
    let map = GlobalMap::build(clouds, &poses, voxel)
        .with_context(|| format!("cannot build the map of {}", run.display()))?;
    Ok((r, map, started.elapsed().as_secs_f64()))
}

/// `revisits`: (cell edge m, pass gap s) of the doubled-wall measure, when asked for.
fn info(
    run: &std::path::Path,
    config: Option<&std::path::Path>,
    json: bool,
    revisits: Option<(f64, f64)>,
) -> Result<()> {
    if let Some((cell, gap)) = revisits {
        anyhow::ensure!(
            cell.is_finite() && (0.05..=10.0).contains(&cell),
            "--revisit-cell-m {cell}: must be in 0.05…10 m"
        );
        anyhow::ensure!(
            gap.is_finite() && gap > 0.0,
            "--revisit-gap-s {gap}: must be a positive number of seconds"
        );
    }
    let (r, map, build_s) = load(run, config, None)?;
    let inputs = &r.inputs;
    let s = MapSummary::new(&map, &r.trajectory, &inputs.targets);
    let rev = revisits.map(|(cell, gap)| crate::map::revisits::revisits(&map, cell, gap));
    if json {
        let mut v = serde_json::to_value(&s)?;
        v["build_s"] = build_s.into();
        if let Some(rev) = &rev {
            v["revisits"] = serde_json::to_value(rev)?;
        }
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!("map of {}", run.display());
    println!(
        "  points      {} (voxel {} m, built in {:.2} s)",
        s.points, s.voxel_m, build_s
    );
    println!("  keyframes   {}", s.keyframes);
    if let (Some(lo), Some(hi)) = (s.extent_min_m, s.extent_max_m) {
        println!(
            "  extent (G)  x {:.2} … {:.2} m, y {:.2} … {:.2} m, z {:.2} … {:.2} m ({:.1} × {:.1} × {:.1} m)",
            lo[0],
            hi[0],
            lo[1],
            hi[1],
            lo[2],
            hi[2],
            hi[0] - lo[0],
            hi[1] - lo[1],
            hi[2] - lo[2]
        );
    }
    println!(
        "  origin      {:.7}° N, {:.7}° E, {:.2} m (WGS-84; G = ENU there)",
        inputs.origin.lat_deg(),
        inputs.origin.lon_deg(),
        inputs.origin.h
    );
    println!(
        "  targets     {} surveyed, {} estimated",
        s.targets_surveyed, s.targets_estimated
    );
    println!("  driven      {:.1} m", s.length_driven_m);
    if let Some([a, b]) = s.time_span_s {
        println!(
            "  time        {a:.3} … {b:.3} s since the epoch ({:.1} s)",
            b - a
        );
    }
    if let Some(r) = &rev {
        let cm = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{:.1} cm", v * 100.0));
        println!(
            "  revisits    {} planar cells of {} m seen on two passes ≥ {} s apart ({} on one): \
             offset median {}, p95 {}, max {}; spread about the plane median {}, p95 {} (one pass: {})",
            r.revisited_cells,
            r.cell_m,
            r.min_gap_s,
            r.single_pass_cells,
            cm(r.offset_median_m),
            cm(r.offset_p95_m),
            cm(r.offset_max_m),
            cm(r.spread_revisited_median_m),
            cm(r.spread_revisited_p95_m),
            cm(r.spread_single_median_m)
        );
    }
    Ok(())
}

fn export(
    run: &std::path::Path,
    config: Option<&std::path::Path>,
    output: &std::path::Path,
    formats: &[MapFormat],
    voxel: Option<f64>,
    frame: Frame,
    picture_px: u32,
) -> Result<()> {
    anyhow::ensure!(
        (64..=16_384).contains(&picture_px),
        "--picture-px {picture_px}: must be in 64…16384"
    );
    let (r, map, build_s) = load(run, config, voxel)?;
    let (inputs, trajectory) = (&r.inputs, &r.trajectory);
    let formats: Vec<MapFormat> = if formats.is_empty() {
        crate::map::MapConfig::default().formats
    } else {
        formats.to_vec()
    };
    let enu = EnuFrame::new(inputs.origin);
    let scene = MapScene {
        map: &map,
        trajectory,
        targets: &inputs.targets,
        enu: &enu,
    };
    let written = map_files::write_files(output, &scene, &formats, frame, picture_px)?;
    eprintln!(
        "map: {} points (voxel {} m) built in {:.2} s, written in {:.2} s",
        map.points().len(),
        map.voxel_m(),
        build_s,
        written.write_s
    );
    for f in &written.files {
        println!("{}", f.display());
    }
    Ok(())
}

/// `map update`: the earlier map, superseded where the later drive re-surveyed, plus the later
/// drive's keyframes, written into `output` with the map's files.
fn update(
    earlier: &std::path::Path,
    later: &std::path::Path,
    config: Option<&std::path::Path>,
    output: &std::path::Path,
    margin_m: f64,
) -> Result<()> {
    anyhow::ensure!(
        margin_m.is_finite() && (0.0..=50.0).contains(&margin_m),
        "--margin-m {margin_m}: must be in 0…50 m"
    );
    let (a, b) = (read_run(earlier, config)?, read_run(later, config)?);
    let (oa, ob) = (&a.inputs.origin, &b.inputs.origin);
    anyhow::ensure!(
        (oa.lat - ob.lat).abs() < 1e-9
            && (oa.lon - ob.lon).abs() < 1e-9
            && (oa.h - ob.h).abs() < 1e-3,
        "{} and {} are in the frames of different origins",
        earlier.display(),
        later.display()
    );
    let (a_end, b_start) = (
        a.trajectory.last().map(|p| p.0),
        b.trajectory.first().map(|p| p.0),
    );
    anyhow::ensure!(
        matches!((a_end, b_start), (Some(e), Some(s)) if e < s),
        "{} must be the later drive: its trajectory starts before {}'s ends",
        later.display(),
        earlier.display()
    );
    let started = Instant::now();
    let mut stats = crate::map::update::UpdateStats::default();
    let (mut clouds, mut poses) =
        crate::map::update::supersede(a.clouds, &a.poses, &b.poses, margin_m, &mut stats);
    stats.later_keyframes = b.clouds.len();
    stats.later_points = b.clouds.iter().map(|c| c.len()).sum();
    clouds.extend(b.clouds);
    poses.extend(b.poses);
    // The targets of both, the later drive's where both have one.
    let mut targets = a.inputs.targets.clone();
    for t in &b.inputs.targets {
        targets.retain(|x| x.id != t.id);
        targets.push(*t);
    }
    targets.sort_by_key(|t| t.id);
    std::fs::create_dir_all(output)
        .with_context(|| format!("cannot create {}", output.display()))?;
    let mut w = crate::eval::TumWriter::create(output.join("trajectory.tum"))?;
    for (t, p) in a.trajectory.iter().chain(&b.trajectory) {
        w.write(*t, p)?;
    }
    w.finish()?;
    let cfg = crate::map::MapConfig {
        voxel_m: a.inputs.voxel_m,
        ..Default::default()
    };
    let written = map_files::write_run(output, clouds, &poses, &targets, oa, &cfg)?;
    eprintln!(
        "map update: {} of the earlier {} points superseded ({} keyframes emptied, {} kept), {} \
         keyframes ({} points) of the later drive added, in {:.2} s",
        stats.superseded_points,
        stats.earlier_points,
        stats.emptied_keyframes,
        stats.earlier_keyframes - stats.emptied_keyframes,
        stats.later_keyframes,
        stats.later_points,
        started.elapsed().as_secs_f64()
    );
    if let Some(m) = &written.summary {
        eprintln!("map update: {} points, {} keyframes", m.points, m.keyframes);
    }
    for f in &written.files {
        println!("{}", f.display());
    }
    Ok(())
}
