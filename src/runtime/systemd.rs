//! systemd's notification protocol (sd_notify(3)), written by hand: one datagram per message
//! to the socket in `$NOTIFY_SOCKET`. Outside systemd (no such variable) nothing is sent.
//!
//! `READY=1` once the drivers run, the services exist and the IMU delivers (consumers can
//! connect; the alignment that follows may take minutes and is not part of the start);
//! `STATUS=` says what the pose is worth right now (aligning, waiting for standstill,
//! navigating, degraded, resumed, or the IMU silent); `WATCHDOG=1` every half watchdog period,
//! but only while the estimator takes IMU samples (a stuck estimator thread, or an IMU gone
//! for good, gets the service restarted). No `EXTEND_TIMEOUT_USEC`: systemd honours it only
//! before READY=1 and while stopping, and neither waits on the alignment.

use super::estimator_thread::Progress;
use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// A connection to systemd's notification socket, if there is one.
pub struct Notifier {
    socket: Option<(UnixDatagram, SocketAddr)>,
    /// `$WATCHDOG_USEC`, when the unit has `WatchdogSec=`.
    pub watchdog: Option<Duration>,
}

impl Notifier {
    pub fn from_env() -> Self {
        let socket = std::env::var_os("NOTIFY_SOCKET").and_then(|path| {
            let path = path.to_string_lossy().into_owned();
            let addr = if let Some(name) = path.strip_prefix('@') {
                use std::os::linux::net::SocketAddrExt;
                SocketAddr::from_abstract_name(name.as_bytes()).ok()?
            } else {
                SocketAddr::from_pathname(&path).ok()?
            };
            Some((UnixDatagram::unbound().ok()?, addr))
        });
        let watchdog = std::env::var("WATCHDOG_USEC")
            .ok()
            .and_then(|v| v.parse::<u64>().ok())
            .filter(|&us| us > 0)
            .map(Duration::from_micros);
        Self { socket, watchdog }
    }

    /// Sends `state` (e.g. "READY=1\nSTATUS=navigating"); failures are ignored, as
    /// sd_notify's are: the daemon must run without systemd too.
    pub fn notify(&self, state: &str) {
        if let Some((sock, addr)) = &self.socket {
            let _ = sock.send_to_addr(state.as_bytes(), addr);
        }
    }
}

/// The STATUS= text for the state the estimator thread reports.
pub fn status_text(
    progress: &Progress,
    imu_silent: Option<Duration>,
    aligning_for: Duration,
    static_duration_s: f64,
) -> String {
    use super::published::status as st;
    let poses = progress.poses.load(Ordering::Relaxed);
    let bits = progress.status.load(Ordering::Relaxed);
    if progress.imu_samples.load(Ordering::Relaxed) == 0 {
        return "waiting for the IMU".into();
    }
    if let Some(d) = imu_silent {
        return format!(
            "IMU silent for {:.0} s: no pose (the last one is stale)",
            d.as_secs_f64()
        );
    }
    if bits & st::NAVIGATING == 0 {
        if bits & st::NOT_STILL != 0 {
            return "aligning: the vehicle moves; waiting for standstill".into();
        }
        return format!(
            "aligning: keep the vehicle still ({:.0} of {static_duration_s:.0} s)",
            aligning_for.as_secs_f64().min(static_duration_s)
        );
    }
    let mut s = String::from("navigating");
    if bits & st::RESUMED != 0 {
        s.push_str(" (resumed from the saved state)");
    }
    if bits & st::MAP_LOCKED != 0 {
        s.push_str(", locked to the saved map");
    }
    if bits & st::DEGRADED != 0 {
        s.push_str(", degraded (see `minenav status`)");
    }
    s.push_str(&format!(" ({poses} poses)"));
    s
}

/// An IMU that delivered nothing for this long makes STATUS say so.
const IMU_SILENCE: Duration = Duration::from_secs(1);

/// Tells systemd how the run goes until the estimator thread ends or `stop` is set.
pub fn supervise(progress: &Progress, stop: &AtomicBool, static_duration_s: f64) {
    let n = Notifier::from_env();
    let mut ready = false;
    let mut last_status = String::new();
    let mut last_status_at = Instant::now();
    let mut samples_seen = 0u64;
    let mut samples_at = Instant::now();
    let mut aligning_since = Instant::now();
    let mut last_pinged = 0u64;
    let mut next_ping = Instant::now();
    while !stop.load(Ordering::Relaxed) && !progress.finished.load(Ordering::Acquire) {
        let samples = progress.imu_samples.load(Ordering::Relaxed);
        if samples != samples_seen {
            samples_seen = samples;
            samples_at = Instant::now();
        }
        let silent =
            (samples > 0 && samples_at.elapsed() > IMU_SILENCE).then(|| samples_at.elapsed());
        if progress.status.load(Ordering::Relaxed) & super::published::status::ALIGNING == 0 {
            aligning_since = Instant::now();
        }
        let status = status_text(
            progress,
            silent,
            aligning_since.elapsed(),
            static_duration_s,
        );
        if samples > 0 && !ready {
            ready = true;
            n.notify(&format!("READY=1\nSTATUS={status}"));
            last_status = status;
        } else if status != last_status && last_status_at.elapsed() >= Duration::from_secs(1) {
            n.notify(&format!("STATUS={status}"));
            last_status = status;
            last_status_at = Instant::now();
        }
        if let Some(period) = n.watchdog
            && Instant::now() >= next_ping
        {
            // Only IMU samples taken earn a ping.
            if samples > last_pinged {
                n.notify("WATCHDOG=1");
                last_pinged = samples;
            }
            next_ping = Instant::now() + period / 2;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    n.notify("STOPPING=1");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn notifies_an_abstract_socket() {
        let name = format!("minenav-test-{}", std::process::id());
        use std::os::linux::net::SocketAddrExt;
        let addr = SocketAddr::from_abstract_name(name.as_bytes()).unwrap();
        let server = UnixDatagram::bind_addr(&addr).unwrap();
        server
            .set_read_timeout(Some(Duration::from_secs(2)))
            .unwrap();
        let n = Notifier {
            socket: Some((UnixDatagram::unbound().unwrap(), addr)),
            watchdog: None,
        };
        n.notify("READY=1");
        let mut buf = [0u8; 64];
        let len = server.recv(&mut buf).unwrap();
        assert_eq!(&buf[..len], b"READY=1");
    }
}
