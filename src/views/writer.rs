//! The thread that renders submitted poses and writes them as PNGs.

use super::strip::{compose_strip, file_stem};
use super::{SeenPose, Vote};
use anyhow::Context;
use neat_plant::{CameraViews, LightPhase, Renderer, View};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::Arc;

/// One picture to write.
#[derive(Debug, Clone)]
pub struct ViewJob {
    /// The pose to render.
    pub seen: SeenPose,
    /// `Some`: one strip with this overlay; `None`: the three views as PNGs.
    pub vote: Option<Vote>,
}

fn save_png(img: &image::RgbImage, path: &Path) -> anyhow::Result<()> {
    img.save_with_format(path, image::ImageFormat::Png)
        .with_context(|| format!("writing {}", path.display()))
}

/// A thread that renders and writes the pictures of submitted poses, so
/// that neither the vehicle loop nor perception waits for PNG encoding.
pub struct ViewWriter {
    submitter: ViewSubmitter,
    closing: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<anyhow::Result<Vec<PathBuf>>>>,
}

/// Hands jobs to a [`ViewWriter`]; a job submitted while the writer is busy
/// is dropped and counted.
#[derive(Clone)]
pub struct ViewSubmitter {
    tx: SyncSender<ViewJob>,
    dropped: Arc<AtomicU64>,
}

impl ViewSubmitter {
    /// Hands a job to the writer; false (and counted) when it is still busy.
    pub fn submit(&self, job: ViewJob) -> bool {
        match self.tx.try_send(job) {
            Ok(()) => true,
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
                false
            }
        }
    }
}

/// What a strip's side file records, so that its picture can be checked
/// against the renderer.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StripInfo {
    /// Plant time, seconds.
    pub time_s: f64,
    /// Rear-axle position, world frame, metres.
    pub position_m: [f64; 2],
    /// Heading, radians.
    pub yaw_rad: f64,
    /// The light's phase, when there is a light.
    pub light_phase: Option<LightPhase>,
    /// Predicted waypoints drawn, NEAT ego frame, metres (empty without a result).
    pub waypoints_m: Vec<[f32; 2]>,
    /// The red-light vote (`None` without a result).
    pub red_light: Option<bool>,
    /// The plant's route (spec or file).
    pub route: String,
    /// The plant's traffic light spec, if any.
    pub light: Option<String>,
}

/// The world a writer's pictures show, recorded beside each strip.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SceneSpec {
    /// The route (spec or file).
    pub route: String,
    /// The traffic light spec, if any.
    pub light: Option<String>,
}

impl ViewWriter {
    /// Starts the writer of pictures of `scene` into `dir` (created if missing).
    pub fn spawn(renderer: Arc<Renderer>, scene: SceneSpec, dir: &Path) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let (tx, rx) = sync_channel::<ViewJob>(1);
        let closing = Arc::new(AtomicBool::new(false));
        let dir = dir.to_path_buf();
        let stop = closing.clone();
        let thread = std::thread::Builder::new()
            .name("neat-views".into())
            .spawn(move || write_jobs(&renderer, &scene, &dir, &rx, &stop))?;
        Ok(Self {
            submitter: ViewSubmitter {
                tx,
                dropped: Arc::new(AtomicU64::new(0)),
            },
            closing,
            thread: Some(thread),
        })
    }

    /// A handle that submits jobs.
    pub fn submitter(&self) -> ViewSubmitter {
        self.submitter.clone()
    }

    /// Jobs dropped because the writer was busy.
    pub fn dropped(&self) -> u64 {
        self.submitter.dropped.load(Ordering::Relaxed)
    }

    /// Writes the jobs still queued, stops the thread; the files written.
    pub fn finish(mut self) -> anyhow::Result<Vec<PathBuf>> {
        self.closing.store(true, Ordering::SeqCst);
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => r,
            Some(Err(_)) => anyhow::bail!("the view writer thread panicked"),
            None => Ok(Vec::new()),
        }
    }
}

fn write_jobs(
    renderer: &Renderer,
    scene: &SceneSpec,
    dir: &Path,
    rx: &Receiver<ViewJob>,
    closing: &AtomicBool,
) -> anyhow::Result<Vec<PathBuf>> {
    let rig = renderer.rig();
    let mut views = CameraViews::new(rig.width_px, rig.height_px);
    let mut written = Vec::new();
    loop {
        let job = match rx.recv_timeout(std::time::Duration::from_millis(50)) {
            Ok(job) => job,
            Err(RecvTimeoutError::Timeout) if !closing.load(Ordering::SeqCst) => continue,
            Err(_) => break,
        };
        renderer.render(&job.seen.pose, &mut views)?;
        match &job.vote {
            Some(vote) => {
                let stem = file_stem("strip", job.seen.time_ns);
                let label = format!("t {:.1} s", job.seen.time_ns as f64 * 1e-9);
                let img = compose_strip(renderer, &views, vote, &label)?;
                let png = dir.join(format!("{stem}.png"));
                save_png(&img, &png)?;
                let (waypoints_m, red_light) = match vote {
                    Vote::Ok {
                        waypoints,
                        red_light,
                    } => (waypoints.to_vec(), Some(*red_light)),
                    Vote::None => (Vec::new(), None),
                };
                let info = StripInfo {
                    time_s: job.seen.time_ns as f64 * 1e-9,
                    position_m: [job.seen.pose.position_m.x, job.seen.pose.position_m.y],
                    yaw_rad: job.seen.pose.yaw_rad,
                    light_phase: job.seen.pose.light,
                    waypoints_m,
                    red_light,
                    route: scene.route.clone(),
                    light: scene.light.clone(),
                };
                let json = dir.join(format!("{stem}.json"));
                std::fs::write(&json, serde_json::to_string_pretty(&info)?)
                    .with_context(|| format!("writing {}", json.display()))?;
                written.push(png);
            }
            None => {
                for view in View::ALL {
                    let name = view.name();
                    let img = views.to_rgb_image(view).context("view buffer size")?;
                    let png = dir.join(format!("{}.png", file_stem(name, job.seen.time_ns)));
                    save_png(&img, &png)?;
                    written.push(png);
                }
            }
        }
    }
    Ok(written)
}
