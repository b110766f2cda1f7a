//! The view's channels (docs/formats.md, "Live view") and how each event becomes messages in
//! Foxglove's well-known schemas (protobuf), or JSON with a JSON schema for minenav's own.
//! Runs on the view thread only.

use super::tap::{Event, WANT_ANY, WANT_MAP, WANT_SWEEP};
use crate::estimator::lidar::SweepSnapshot;
use crate::runtime::payload::{HealthPayload, PosePayload, health_json};
use crate::sensors::{GnssFix, TimeNs};
use foxglove::messages::{
    Color, FrameTransform, FrameTransforms, LocationFix, PackedElementField, PointCloud, Pose,
    PoseInFrame, PosesInFrame, Quaternion, SceneEntity, SceneUpdate, SpherePrimitive,
    TextPrimitive, Timestamp, Vector3, packed_element_field::NumericType,
};
use foxglove::{Channel, Context, RawChannel, Schema};
use nalgebra::{Isometry3, Point3 as NPoint3};
use std::sync::Arc;

/// The map frame (G, ENU at the origin), the body (I) and each LiDAR by its `[[lidar]] name`.
pub const FRAME_G: &str = "G";
pub const FRAME_BODY: &str = "body";

/// A trajectory vertex every this many metres; at most this many vertices (then every other
/// one is dropped and the spacing doubles).
const TRAJECTORY_STEP_M: f64 = 0.2;
const TRAJECTORY_MAX: usize = 20_000;

pub struct Channels {
    pose: Channel<PoseInFrame>,
    tf: Channel<FrameTransforms>,
    sweep: Channel<PointCloud>,
    local_map: Channel<PointCloud>,
    scene: Channel<SceneUpdate>,
    trajectory: Channel<PosesInFrame>,
    gnss: Channel<LocationFix>,
    health: Arc<RawChannel>,
    degeneracy: Arc<RawChannel>,
    /// T_I_L of each LiDAR, sent with every body transform.
    lidars: Vec<(String, Isometry3<f64>)>,
    /// Surveyed targets: id, position in G, radius.
    targets: Vec<(u32, [f64; 3], f64)>,
    /// Keyframes seen so far: T_odom_body (shown under the current T_map_odom).
    keyframes: Vec<Isometry3<f64>>,
    trajectory_poses: Vec<Pose>,
    trajectory_step_m: f64,
    last_trajectory: Option<[f64; 3]>,
    last_pose_t: TimeNs,
}

fn json_schema(name: &str, schema: serde_json::Value) -> Schema {
    Schema::new(name, "jsonschema", schema.to_string().into_bytes())
}

impl Channels {
    pub fn new(ctx: &Arc<Context>, cfg: &crate::config::Config) -> anyhow::Result<Self> {
        let raw = |topic: &str, schema: Schema| {
            ctx.channel_builder(topic)
                .message_encoding("json")
                .schema(schema)
                .build_raw()
                .map_err(|e| anyhow::anyhow!("view channel {topic}: {e}"))
        };
        let health = raw(
            "/minenav/health",
            json_schema(
                "minenav.Health",
                serde_json::json!({
                    "type": "object",
                    "description": "The daemon's 1 Hz health report (minenav status --json) and the view's counters",
                    "required": ["status", "status_names", "poses", "imu_samples", "drivers", "view"],
                    "properties": {
                        "status": {"type": "integer"},
                        "status_names": {"type": "array", "items": {"type": "string"}},
                        "poses": {"type": "integer"},
                        "imu_samples": {"type": "integer"},
                        "drivers": {"type": "array", "items": {"type": "object"}},
                        "view": {
                            "type": "object",
                            "required": ["queued", "dropped", "sent", "errors", "clients"],
                            "properties": {
                                "queued": {"type": "integer"}, "dropped": {"type": "integer"},
                                "sent": {"type": "integer"}, "errors": {"type": "integer"},
                                "clients": {"type": "integer"}
                            }
                        }
                    }
                }),
            ),
        )?;
        let degeneracy = raw(
            "/minenav/degeneracy",
            json_schema(
                "minenav.Degeneracy",
                serde_json::json!({
                    "type": "object",
                    "description": "One LiDAR sweep, as a line of degeneracy.jsonl (docs/formats.md)",
                    "required": ["t", "points_in", "degenerate", "outcome"],
                    "properties": {
                        "t": {"type": "number"},
                        "points_in": {"type": "integer"},
                        "degenerate": {"type": "boolean"},
                        "outcome": {"type": "string"}
                    }
                }),
            ),
        )?;
        let enu = crate::earth::EnuFrame::new(cfg.origin_geodetic());
        let targets = cfg
            .targets
            .iter()
            .map(|t| {
                let p = enu.to_enu(&crate::earth::Geodetic::from_degrees(
                    t.latitude_deg,
                    t.longitude_deg,
                    t.height_m,
                ));
                (t.id, [p.x, p.y, p.z], t.radius_m)
            })
            .collect();
        let lidars = cfg
            .lidars
            .iter()
            .map(|l| Ok((l.name.clone(), l.t_i_l()?)))
            .collect::<anyhow::Result<_>>()?;
        Ok(Self {
            pose: ctx.channel_builder("/minenav/pose").build(),
            tf: ctx.channel_builder("/tf").build(),
            sweep: ctx.channel_builder("/minenav/sweep").build(),
            local_map: ctx.channel_builder("/minenav/local_map").build(),
            scene: ctx.channel_builder("/minenav/targets").build(),
            trajectory: ctx.channel_builder("/minenav/trajectory").build(),
            gnss: ctx.channel_builder("/minenav/gnss").build(),
            health,
            degeneracy,
            lidars,
            targets,
            keyframes: Vec::new(),
            trajectory_poses: Vec::new(),
            trajectory_step_m: TRAJECTORY_STEP_M,
            last_trajectory: None,
            last_pose_t: 0,
        })
    }

    /// What the estimator thread should send, from the channels' subscriptions now.
    pub fn wants(&self) -> u32 {
        let any = [
            self.pose.has_sinks(),
            self.tf.has_sinks(),
            self.trajectory.has_sinks(),
            self.gnss.has_sinks(),
            self.health.has_sinks(),
        ]
        .into_iter()
        .any(|b| b);
        let sweep = self.sweep.has_sinks() || self.degeneracy.has_sinks() || self.scene.has_sinks();
        let map = self.local_map.has_sinks();
        let mut w = 0;
        if any || sweep || map {
            w |= WANT_ANY;
        }
        if sweep {
            w |= WANT_SWEEP;
        }
        if map {
            w |= WANT_MAP;
        }
        w
    }

    /// Logs what one event shows; returns the messages logged. `t_map_odom`: the backend's
    /// correction now (clouds and keyframes are drawn under it, as the published pose is).
    pub fn handle(
        &mut self,
        e: Event,
        t_map_odom: &Isometry3<f64>,
        view: serde_json::Value,
    ) -> u64 {
        match e {
            Event::Pose(p) => self.pose(&p),
            Event::Health(h) => self.health(&h, t_map_odom, view),
            Event::Sweep(s) => self.sweep(&s, t_map_odom),
            Event::LocalMap { t, points } => {
                let rgb = cloud(t, &points, None, t_map_odom);
                self.local_map.log_with_time(&rgb, stamp_ns(t));
                1
            }
            Event::Gnss(g) => self.gnss(&g),
        }
    }

    fn pose(&mut self, p: &PosePayload) -> u64 {
        let ts = timestamp(p.t_ns);
        let pose = Pose {
            position: Some(Vector3 {
                x: p.position_m[0],
                y: p.position_m[1],
                z: p.position_m[2],
            }),
            orientation: Some(Quaternion {
                x: p.quaternion_xyzw[0],
                y: p.quaternion_xyzw[1],
                z: p.quaternion_xyzw[2],
                w: p.quaternion_xyzw[3],
            }),
        };
        self.pose.log_with_time(
            &PoseInFrame {
                timestamp: Some(ts),
                frame_id: FRAME_G.into(),
                pose: Some(pose),
            },
            stamp_ns(p.t_ns),
        );
        let mut transforms = vec![FrameTransform {
            timestamp: Some(ts),
            parent_frame_id: FRAME_G.into(),
            child_frame_id: FRAME_BODY.into(),
            translation: pose.position,
            rotation: pose.orientation,
        }];
        for (name, t) in &self.lidars {
            let (translation, rotation) = parts(t);
            transforms.push(FrameTransform {
                timestamp: Some(ts),
                parent_frame_id: FRAME_BODY.into(),
                child_frame_id: name.clone(),
                translation: Some(translation),
                rotation: Some(rotation),
            });
        }
        self.tf
            .log_with_time(&FrameTransforms { transforms }, stamp_ns(p.t_ns));
        // The trajectory gains a vertex every step travelled, thinned when it grows long.
        let here = p.position_m;
        let far = self.last_trajectory.is_none_or(|l| {
            let d: f64 = (0..3).map(|i| (here[i] - l[i]).powi(2)).sum();
            d.sqrt() >= self.trajectory_step_m
        });
        if far {
            self.trajectory_poses.push(pose);
            self.last_trajectory = Some(here);
            if self.trajectory_poses.len() > TRAJECTORY_MAX {
                let kept = self.trajectory_poses.iter().step_by(2).cloned().collect();
                self.trajectory_poses = kept;
                self.trajectory_step_m *= 2.0;
            }
        }
        self.last_pose_t = p.t_ns;
        2
    }

    /// The health report, and once a second the trajectory and the scene.
    fn health(
        &mut self,
        h: &HealthPayload,
        t_map_odom: &Isometry3<f64>,
        mut view: serde_json::Value,
    ) -> u64 {
        let mut v = health_json(h);
        v["view"] = view.take();
        // Measurement time of the newest pose: the stream's clock (a replay's is the log's).
        let t = if self.last_pose_t > 0 {
            self.last_pose_t
        } else {
            h.t_ns
        };
        self.health.log_with_meta(
            v.to_string().as_bytes(),
            foxglove::PartialMetadata::with_log_time(stamp_ns(t)),
        );
        self.trajectory.log_with_time(
            &PosesInFrame {
                timestamp: Some(timestamp(t)),
                frame_id: FRAME_G.into(),
                poses: self.trajectory_poses.clone(),
            },
            stamp_ns(t),
        );
        self.scene
            .log_with_time(&self.scene_update(t, t_map_odom), stamp_ns(t));
        3
    }

    /// Keyframes as small spheres (one entity), each surveyed target as its own entity: a
    /// sphere of its radius and its id.
    fn scene_update(&self, t: TimeNs, t_map_odom: &Isometry3<f64>) -> SceneUpdate {
        let ts = timestamp(t);
        let sphere = |p: [f64; 3], d: f64, color: Color| SpherePrimitive {
            pose: Some(Pose {
                position: Some(Vector3 {
                    x: p[0],
                    y: p[1],
                    z: p[2],
                }),
                orientation: Some(Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    w: 1.0,
                }),
            }),
            size: Some(Vector3 { x: d, y: d, z: d }),
            color: Some(color),
        };
        let blue = Color {
            r: 0.2,
            g: 0.5,
            b: 1.0,
            a: 0.8,
        };
        let orange = Color {
            r: 1.0,
            g: 0.55,
            b: 0.0,
            a: 0.9,
        };
        let mut entities = vec![SceneEntity {
            timestamp: Some(ts),
            frame_id: FRAME_G.into(),
            id: "keyframes".into(),
            spheres: self
                .keyframes
                .iter()
                .map(|k| {
                    let p = (t_map_odom * k).translation.vector;
                    sphere([p.x, p.y, p.z], 0.3, blue)
                })
                .collect(),
            ..SceneEntity::default()
        }];
        for (id, p, r) in &self.targets {
            entities.push(SceneEntity {
                timestamp: Some(ts),
                frame_id: FRAME_G.into(),
                id: format!("target/{id}"),
                spheres: vec![sphere(*p, 2.0 * r, orange)],
                texts: vec![TextPrimitive {
                    pose: Some(Pose {
                        position: Some(Vector3 {
                            x: p[0],
                            y: p[1],
                            z: p[2] + r + 0.3,
                        }),
                        orientation: Some(Quaternion {
                            x: 0.0,
                            y: 0.0,
                            z: 0.0,
                            w: 1.0,
                        }),
                    }),
                    billboard: true,
                    font_size: 14.0,
                    scale_invariant: true,
                    color: Some(Color {
                        r: 1.0,
                        g: 1.0,
                        b: 1.0,
                        a: 1.0,
                    }),
                    text: format!("T{id}"),
                }],
                ..SceneEntity::default()
            });
        }
        SceneUpdate {
            deletions: Vec::new(),
            entities,
        }
    }

    fn sweep(&mut self, s: &SweepSnapshot, t_map_odom: &Isometry3<f64>) -> u64 {
        let pose = t_map_odom * s.t_odom_body;
        let msg = cloud(s.t, &s.points, Some(&s.intensities), &pose);
        self.sweep.log_with_time(&msg, stamp_ns(s.t));
        let line = serde_json::to_string(&s.report).unwrap_or_default();
        self.degeneracy.log_with_meta(
            line.as_bytes(),
            foxglove::PartialMetadata::with_log_time(stamp_ns(s.t)),
        );
        if s.keyframe {
            self.keyframes.push(s.t_odom_body);
        }
        2
    }

    fn gnss(&mut self, g: &GnssFix) -> u64 {
        self.gnss.log_with_time(
            &LocationFix {
                timestamp: Some(timestamp(g.t)),
                frame_id: "gnss".into(),
                latitude: g.latitude_deg,
                longitude: g.longitude_deg,
                altitude: g.altitude_m,
                position_covariance: g.position_covariance.to_vec(),
                position_covariance_type: i32::from(g.position_covariance_type),
                ..LocationFix::default()
            },
            stamp_ns(g.t),
        );
        1
    }
}

/// Points (in the frame `to_g` maps into G) as a PointCloud in G: x y z float32, and
/// intensity float32 when given.
fn cloud(
    t: TimeNs,
    points: &[[f32; 3]],
    intensity: Option<&[f32]>,
    to_g: &Isometry3<f64>,
) -> PointCloud {
    let field = |name: &str, offset: u32| PackedElementField {
        name: name.into(),
        offset,
        r#type: NumericType::Float32 as i32,
    };
    let mut fields = vec![field("x", 0), field("y", 4), field("z", 8)];
    let stride = if intensity.is_some() {
        fields.push(field("intensity", 12));
        16
    } else {
        12
    };
    let mut data = Vec::with_capacity(points.len() * stride);
    for (k, p) in points.iter().enumerate() {
        let q = to_g * NPoint3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        for c in [q.x, q.y, q.z] {
            data.extend_from_slice(&(c as f32).to_le_bytes());
        }
        if let Some(i) = intensity {
            data.extend_from_slice(&i.get(k).copied().unwrap_or(0.0).to_le_bytes());
        }
    }
    PointCloud {
        timestamp: Some(timestamp(t)),
        frame_id: FRAME_G.into(),
        pose: Some(Pose {
            position: Some(Vector3 {
                x: 0.0,
                y: 0.0,
                z: 0.0,
            }),
            orientation: Some(Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 1.0,
            }),
        }),
        point_stride: stride as u32,
        fields,
        data: data.into(),
    }
}

fn parts(t: &Isometry3<f64>) -> (Vector3, Quaternion) {
    let v = t.translation.vector;
    let q = t.rotation.quaternion();
    (
        Vector3 {
            x: v.x,
            y: v.y,
            z: v.z,
        },
        Quaternion {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        },
    )
}

/// Log time of a message: its measurement time (before 1970 — never in practice — is 0).
fn stamp_ns(t: TimeNs) -> u64 {
    t.max(0) as u64
}

fn timestamp(t: TimeNs) -> Timestamp {
    let t = t.max(0);
    Timestamp::new(
        (t / 1_000_000_000).min(i64::from(u32::MAX)) as u32,
        (t % 1_000_000_000) as u32,
    )
}
