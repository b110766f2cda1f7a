//! The live view (issue 22): what the daemon (or a replay) estimates, streamed to Foxglove on
//! its WebSocket protocol and/or recorded into an MCAP file Foxglove opens offline — the same
//! channels either way (`channels.rs`; docs/formats.md, "Live view").
//!
//! ```text
//!  estimator thread ──ViewTap: bounded queue, drops + counts──▶ view thread ──▶ foxglove Context
//!   (fixed-size pose copies, decimated; sweeps                  (builds the      ├─ WebSocket server
//!    and the map only while subscribed)                          messages)       └─ MCAP writer
//! ```
//!
//! The view never slows the estimator: the estimator thread only copies into the queue (and
//! only what some sink wants), the messages are built on the view thread, and the SDK's server
//! keeps a bounded backlog per client that drops the oldest when a client is slow. A server
//! that cannot start (a port in use) is logged and counted (`device_errors` of the health
//! report's `view` slot) and navigation goes on; only `minenav replay --view`, which has no
//! other purpose, stops with the error.

pub mod channels;
pub mod config;
pub mod tap;

pub use config::ViewConfig;
pub use tap::{ViewShared, ViewTap};

use crate::config::Config;
use crate::runtime::backend::MapOdomCell;
use anyhow::{Context as _, Result, bail};
use crossbeam_queue::ArrayQueue;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::thread::JoinHandle;
use std::time::Duration;

/// What to do with the view's channels.
#[derive(Clone, Debug, Default)]
pub struct ViewOptions<'a> {
    /// Serve them over WebSocket at `[view] bind`:`port`.
    pub serve: bool,
    /// Record them into this MCAP file.
    pub record: Option<&'a Path>,
    /// The estimator waits for a full queue instead of dropping (a replay: nothing is lost).
    pub lossless: bool,
    /// A server that cannot start is an error instead of logged and counted.
    pub strict: bool,
}

/// The running view thread.
pub struct View {
    pub shared: Arc<ViewShared>,
    /// Where the server listens (the port actually bound), if it runs.
    pub addr: Option<SocketAddr>,
    thread: Option<JoinHandle<()>>,
}

/// Starts the view thread; the tap is the estimator thread's end. `cell`: the backend's
/// correction, under which clouds and keyframes are drawn (as the published pose is).
pub fn start(cfg: &Config, opts: &ViewOptions, cell: Arc<MapOdomCell>) -> Result<(ViewTap, View)> {
    let ctx = foxglove::Context::new();
    let mut channels = channels::Channels::new(&ctx, cfg)?;
    let shared = Arc::new(ViewShared::default());
    let mcap = match opts.record {
        Some(path) => Some(
            ctx.mcap_writer()
                .create_new_buffered_file(path)
                .with_context(|| format!("--record-view: cannot create {}", path.display()))?,
        ),
        None => None,
    };
    let v = &cfg.view;
    let mut addr = None;
    let server = if opts.serve {
        match ctx
            .websocket_server()
            .name("minenav")
            .bind(v.bind.clone(), v.port)
            .start_blocking()
        {
            Ok(h) => {
                let a = SocketAddr::new(v.bind.parse().unwrap_or([127, 0, 0, 1].into()), h.port());
                tracing::info!("view: serving ws://{a} (Foxglove: Open connection)");
                addr = Some(a);
                Some(h)
            }
            Err(e) if opts.strict => {
                bail!("view: cannot serve on {}:{}: {e}", v.bind, v.port)
            }
            Err(e) => {
                shared.errors.fetch_add(1, Ordering::Relaxed);
                tracing::error!(
                    "view: cannot serve on {}:{}: {e}; navigating on without the view",
                    v.bind,
                    v.port
                );
                None
            }
        }
    } else {
        None
    };
    // What the sinks want before the first event (a recording wants everything from the start).
    shared.wants.store(channels.wants(), Ordering::Relaxed);
    tracing::debug!("view: the sinks want {:#b}", channels.wants());
    let queue = Arc::new(ArrayQueue::new(v.queue));
    let (q, s) = (Arc::clone(&queue), Arc::clone(&shared));
    let thread = std::thread::Builder::new()
        .name("view".into())
        .spawn(move || {
            // The context binds channels to sinks: it lives as long as the thread.
            let _ctx = ctx;
            let mut mcap = mcap;
            let mut server = server;
            loop {
                let clients = server.as_ref().map_or(0, |h| h.client_count());
                s.clients.store(clients as u64, Ordering::Relaxed);
                s.wants.store(channels.wants(), Ordering::Relaxed);
                let mut busy = false;
                while let Some(e) = q.pop() {
                    busy = true;
                    // The view's own counters go out with the health report.
                    let view = matches!(e, tap::Event::Health(_)).then(|| {
                        serde_json::json!({
                            "queued": s.queued.load(Ordering::Relaxed),
                            "dropped": s.dropped.load(Ordering::Relaxed),
                            "sent": s.sent.load(Ordering::Relaxed),
                            "errors": s.errors.load(Ordering::Relaxed),
                            "clients": clients,
                        })
                    });
                    let n = channels.handle(e, &cell.get(), view.unwrap_or_default());
                    s.sent.fetch_add(n, Ordering::Relaxed);
                }
                if !busy && s.closed.load(Ordering::Acquire) && q.is_empty() {
                    break;
                }
                if !busy {
                    std::thread::park_timeout(Duration::from_millis(50));
                }
            }
            if let Some(m) = mcap.take()
                && let Err(e) = m.close()
            {
                s.errors.fetch_add(1, Ordering::Relaxed);
                tracing::error!("--record-view: cannot finish the recording: {e}");
            }
            if let Some(h) = server.take() {
                h.stop().wait_blocking();
            }
            s.ended.store(true, Ordering::Release);
        })
        .context("spawning the view thread")?;
    let tap = ViewTap::new(
        queue,
        Arc::clone(&shared),
        thread.thread().clone(),
        v,
        opts.lossless,
    );
    Ok((
        tap,
        View {
            shared,
            addr,
            thread: Some(thread),
        },
    ))
}

impl View {
    /// Blocks until some client subscribes to a channel (`minenav replay --view`: the replay
    /// starts when someone watches).
    pub fn wait_for_subscriber(&self) {
        while self.shared.wants.load(Ordering::Relaxed) & tap::WANT_ANY == 0 {
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits for the view thread to send what is queued and close (the tap must be dropped
    /// first).
    pub fn finish(mut self) {
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
