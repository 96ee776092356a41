//! The plant's camera views into three V4L2 output nodes
//! (`neat-rt plant --v4l2-out`): a thread renders the newest submitted pose
//! and queues the front, left and right view into their nodes, so that a
//! camera bench (vivid's loop-back, or an HDMI or GMSL injector) shows the
//! runtime's cameras the simulated world.

use anyhow::Context;
use neat_cameras::OutputNode;
use neat_plant::{CameraViews, RenderPose, Renderer, View};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

/// How long the writer waits for a pose when none is new.
const IDLE: std::time::Duration = std::time::Duration::from_millis(2);

/// A thread writing rendered views into output nodes.
pub struct V4l2Out {
    latest: Arc<Mutex<Option<RenderPose>>>,
    closing: Arc<AtomicBool>,
    frames: Arc<AtomicU64>,
    thread: Option<std::thread::JoinHandle<anyhow::Result<()>>>,
}

impl V4l2Out {
    /// Opens `devices` (front, left, right) as RGB24 outputs of the
    /// renderer's view size and starts the writer.
    pub fn spawn(renderer: Renderer, devices: &[String; 3]) -> anyhow::Result<Self> {
        let (w, h) = (renderer.rig().width_px, renderer.rig().height_px);
        let mut nodes = Vec::with_capacity(3);
        for (dev, view) in devices.iter().zip(View::ALL) {
            nodes.push(
                OutputNode::open(dev, w, h)
                    .with_context(|| format!("--v4l2-out {dev} ({view:?} view, {w}x{h} px)"))?,
            );
        }
        let latest = Arc::new(Mutex::new(None::<RenderPose>));
        let closing = Arc::new(AtomicBool::new(false));
        let frames = Arc::new(AtomicU64::new(0));
        let (l, c, f) = (latest.clone(), closing.clone(), frames.clone());
        let thread = std::thread::Builder::new()
            .name("neat-v4l2-out".into())
            .spawn(move || -> anyhow::Result<()> {
                let mut views = CameraViews::new(w, h);
                let mut img = image::RgbImage::new(w, h);
                while !c.load(Ordering::Relaxed) {
                    let pose = l.lock().unwrap_or_else(|e| e.into_inner()).take();
                    let Some(pose) = pose else {
                        std::thread::sleep(IDLE);
                        continue;
                    };
                    renderer.render(&pose, &mut views)?;
                    for (node, view) in nodes.iter_mut().zip(View::ALL) {
                        img.copy_from_slice(views.view(view));
                        node.write(&img)?;
                    }
                    f.fetch_add(1, Ordering::Relaxed);
                }
                Ok(())
            })
            .context("spawning the V4L2 output thread")?;
        Ok(Self {
            latest,
            closing,
            frames,
            thread: Some(thread),
        })
    }

    /// Makes `pose` the next one written (a pose not yet taken is replaced).
    pub fn submit(&self, pose: RenderPose) {
        if let Ok(mut slot) = self.latest.try_lock() {
            *slot = Some(pose);
        }
    }

    /// Frame sets written so far.
    pub fn frames(&self) -> u64 {
        self.frames.load(Ordering::Relaxed)
    }

    /// Stops the writer; returns the frame sets written, or its error.
    pub fn finish(mut self) -> anyhow::Result<u64> {
        self.closing.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.join()
                .map_err(|_| anyhow::anyhow!("the V4L2 output thread panicked"))??;
        }
        Ok(self.frames())
    }
}
