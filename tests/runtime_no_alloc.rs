//! The estimator thread does not touch the heap per IMU sample once aligned: queue → merge →
//! estimator → pose payload → sink, with wheel ticks merged in and the 1 Hz health report,
//! counted by an allocator that counts only on that thread; with the recording on.

use minenav::config::Config;
use minenav::estimator::Estimator;
use minenav::runtime::Wiring;
use minenav::runtime::estimator_thread::{EstimatorLoop, PoseSink};
use minenav::runtime::payload::{HealthPayload, PosePayload, kind};
use minenav::sensors::{ImuSample, Measurement, WheelTicks};
use nalgebra::{Rotation3, Vector3};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

struct Counting;
thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            ALLOCATIONS.with(|a| a.set(a.get() + 1));
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            ALLOCATIONS.with(|a| a.set(a.get() + 1));
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Records the allocation count at each pose.
struct Recorder {
    at_pose: Vec<(bool, u64)>,
    health: u64,
}
impl PoseSink for Recorder {
    fn pose(&mut self, p: &PosePayload) {
        let n = ALLOCATIONS.with(Cell::get);
        COUNTING.with(|c| c.set(false)); // the recorder's own pushes do not count
        self.at_pose.push((p.status & 2 != 0, n));
        COUNTING.with(|c| c.set(true));
    }
    fn health(&mut self, _: &HealthPayload) {
        self.health += 1;
    }
}

#[test]
fn estimator_thread_does_not_allocate_per_imu_sample() {
    run_loop(None);
}

/// The live view on, every channel subscribed (a recording wants them all): the estimator
/// thread's share (decimated pose copies, the health report into the view's queue) still
/// allocates nothing.
#[test]
fn estimator_thread_does_not_allocate_per_imu_sample_with_the_view_recording() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("view.mcap");
    run_loop(Some(&rec));
    let size = std::fs::metadata(&rec).unwrap().len();
    assert!(size > 10_000, "the recording holds {size} bytes");
}

fn run_loop(record_view: Option<&std::path::Path>) {
    let text = "[origin]\nlatitude_deg = 39.0\nlongitude_deg = 110.0\nheight_m = 1200.0\n\
                [alignment]\nstatic_duration_s = 2.0\n";
    let cfg = Config::from_toml_str(text, "test").unwrap();
    let frame = minenav::earth::EnuFrame::new(cfg.origin_geodetic());
    let r = Rotation3::from_euler_angles(0.01, -0.02, 0.7).into_inner();
    let gyro = r.transpose() * frame.earth_rate();
    let accel = r.transpose() * -frame.gravity(&Vector3::zeros());
    let wiring = Wiring::new(Arc::new(AtomicBool::new(false)));
    let (imu_tx, _, imu) = wiring.link("imu", kind::IMU, 0);
    let (wheel_tx, _, wheel) = wiring.link("wheel", kind::WHEEL, 0);
    let looper = EstimatorLoop::new(
        Estimator::new(&cfg).unwrap(),
        frame,
        imu,
        vec![wheel],
        &wiring,
    );
    let (mut looper, view) = match record_view {
        Some(path) => {
            let opts = minenav::runtime::view::ViewOptions {
                record: Some(path),
                ..Default::default()
            };
            let (tap, view) =
                minenav::runtime::view::start(&cfg, &opts, Arc::clone(&wiring.cell)).unwrap();
            (looper.with_view(tap), Some(view))
        }
        None => (looper, None),
    };
    // Recording on: every measurement also goes to the recorder (its thread's allocations are
    // not counted; the hand-over on this thread must not allocate).
    let rec_dir = tempfile::tempdir().unwrap();
    let rec_cfg = minenav::runtime::recorder::RecordConfig {
        enabled: true,
        ..Default::default()
    };
    let (tap, body) = minenav::runtime::recorder::recorder(
        &rec_cfg,
        rec_dir.path().to_path_buf(),
        Box::new(minenav::runtime::recorder::files::Files),
    );
    looper.record_into(tap);
    let recorder = std::thread::spawn(body);
    let wake = Arc::clone(&wiring.wake);
    let estimator_thread = std::thread::spawn(move || {
        let mut sink = Recorder {
            at_pose: Vec::with_capacity(4000),
            health: 0,
        };
        COUNTING.with(|c| c.set(true));
        looper.run(&mut sink, &wake);
        COUNTING.with(|c| c.set(false));
        sink
    });
    // 3000 samples at 100 Hz (30 s of sensor time: alignment, then ~28 s navigating) and
    // wheel ticks at 20 Hz, pushed over ≥ 1.5 s of host time so a health report falls inside.
    for k in 0..3000i64 {
        let t = k * 10_000_000;
        if k % 5 == 0 {
            assert!(wheel_tx.send(Measurement::Wheel(WheelTicks {
                t,
                left: 0,
                right: 0
            })));
        }
        assert!(imu_tx.send(Measurement::Imu(ImuSample { t, gyro, accel })));
        if k % 2 == 0 {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
    }
    drop((imu_tx, wheel_tx));
    let sink = estimator_thread.join().unwrap();
    if let Some(v) = view {
        assert_eq!(
            v.shared.dropped.load(std::sync::atomic::Ordering::Relaxed),
            0
        );
        v.finish();
    }
    let recorded = recorder.join().unwrap();
    assert_eq!(recorded.written, 3000 + 600, "{recorded:?}");
    assert_eq!(sink.at_pose.len(), 3000);
    assert!(sink.health >= 3, "health reports: {}", sink.health);
    let first_nav = sink.at_pose.iter().position(|p| p.0).expect("aligned");
    // Allow the first navigating second to settle (one-time buffers), then count.
    let from = first_nav + 100;
    let (a, b) = (sink.at_pose[from].1, sink.at_pose.last().unwrap().1);
    assert_eq!(
        b - a,
        0,
        "{} allocations over {} IMU samples",
        b - a,
        sink.at_pose.len() - from
    );
}
