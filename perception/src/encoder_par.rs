//! The encoder as per-camera ResNet trunks on persistent worker threads.
//!
//! The exporter writes the encoder also split into a trunk **head** (one
//! camera: normalisation, stem, `layer1`, `layer2`), a trunk **tail**
//! (`layer3`, `layer4`, pool, that camera's tokens) and the **fusion** (token
//! concatenation, embeddings, GPT blocks, final LayerNorm); see
//! [`neat_models::contract::SplitEncoderContract`]. tract's multithread
//! executor only parallelises the matrix products (not im2col, pooling or the
//! element-wise ops), so running whole trunks side by side keeps both cores
//! busier than one batched trunk on a 2-thread executor.
//!
//! # Schedule
//! `W` worker threads (spawned once when [`crate::Perception`] is built, joined on
//! drop) each own a head and a tail state built from shared plans with the
//! single-thread executor. A frame is a fixed list of rounds, computed once:
//! each round hands one job to each worker, heads first, then the tails whose
//! head finished in an earlier round. With 3 cameras and 2 workers:
//! `[head 0, head 1]`, `[head 2, tail 0]`, `[tail 1, tail 2]`. Jobs travel
//! over bounded `std::sync::mpsc` channels (preallocated ring, no lock held by
//! the caller while it waits); tensors travel as `Arc<Tensor>` without
//! copies. The fusion then runs on the calling thread with the caller's
//! executor (the `threads`-thread executor of [`crate::Perception`]).
//!
//! # Errors
//! A failing graph comes back as [`PerceptionError::Run`] naming it
//! (`encoder head`, `encoder tail`, `encoder fusion`). A panic inside a job
//! is caught on the worker, reported the same way, and that worker's states
//! are rebuilt; a worker thread that is gone (its channel closed) is reported
//! as an error on every later frame, never a hang. Every round collects the
//! replies of every job it handed out before returning, so an error leaves no
//! stale reply behind.
//!
//! # Determinism
//! Every head and tail runs the same plan with the single-thread executor, so
//! a slot's result does not depend on which worker ran it or in what order the
//! workers finished; the fusion consumes the tokens in slot order. The same
//! inputs therefore give bit-identical features run to run (tested). On the
//! machines tested the features are also bit-identical to `encoder.onnx`'s
//! at one thread; the tests bound the difference at 1e-5.

use crate::error::PerceptionError;
use crate::graph::Plan;
use neat_models::contract::{ENCODER_FUSION_FILE, ENCODER_HEAD_FILE, ENCODER_TAIL_FILE};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::sync::Arc;
use std::thread::JoinHandle;
use tract_onnx::prelude::*;

/// Graph names used in errors.
const HEAD: &str = "encoder head";
const TAIL: &str = "encoder tail";
const FUSION: &str = "encoder fusion";
/// Most worker threads one encoder uses.
const MAX_WORKERS: usize = 16;

/// One unit of work for a worker.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Step {
    /// Trunk head of image slot `n`.
    Head(usize),
    /// Trunk tail of image slot `n`.
    Tail(usize),
}

enum Job {
    Run(Step, Arc<Tensor>),
    /// Test hook: panic inside the job (caught like a tract panic).
    #[cfg(test)]
    Panic,
    /// Test hook: the worker thread exits without replying.
    #[cfg(test)]
    Exit,
}

type Reply = Result<Arc<Tensor>, (&'static str, String)>;

struct Worker {
    jobs: Option<SyncSender<Job>>,
    replies: Receiver<Reply>,
    handle: Option<JoinHandle<()>>,
}

struct States {
    head: TypedSimpleState,
    tail: TypedSimpleState,
}

impl States {
    fn spawn(head: &Plan, tail: &Plan) -> Result<Self, (&'static str, String)> {
        Ok(Self {
            head: head.spawn().map_err(|e| (HEAD, format!("{e:#}")))?,
            tail: tail.spawn().map_err(|e| (TAIL, format!("{e:#}")))?,
        })
    }

    fn run(&mut self, step: Step, input: Arc<Tensor>) -> Reply {
        let (state, name) = match step {
            Step::Head(_) => (&mut self.head, HEAD),
            Step::Tail(_) => (&mut self.tail, TAIL),
        };
        let mut outs = state
            .run(tvec![TValue::from_const(input)])
            .map_err(|e| (name, format!("{e:#}")))?;
        if outs.is_empty() {
            return Err((name, "no output".to_string()));
        }
        Ok(outs.swap_remove(0).into_arc_tensor())
    }
}

fn worker_main(head: Plan, tail: Plan, jobs: Receiver<Job>, replies: SyncSender<Reply>) {
    let mut states = match States::spawn(&head, &tail) {
        Ok(s) => {
            let _ = replies.send(Ok(Arc::new(Tensor::default())));
            s
        }
        Err(e) => {
            let _ = replies.send(Err(e));
            return;
        }
    };
    for job in jobs {
        let (step, input, test_panic) = match job {
            Job::Run(step, input) => (step, input, false),
            #[cfg(test)]
            Job::Panic => (Step::Head(0), Arc::new(Tensor::default()), true),
            #[cfg(test)]
            Job::Exit => return,
        };
        let result = catch_unwind(AssertUnwindSafe(|| {
            if test_panic {
                panic!("test panic");
            }
            states.run(step, input)
        }));
        let reply = match result {
            Ok(r) => r,
            Err(p) => {
                let name = match step {
                    Step::Head(_) => HEAD,
                    Step::Tail(_) => TAIL,
                };
                let msg = format!("worker panicked: {}", panic_message::panic_message(&p));
                // The interrupted states may be inconsistent: start afresh.
                match States::spawn(&head, &tail) {
                    Ok(s) => states = s,
                    Err(e) => {
                        let _ = replies.send(Err(e));
                        return;
                    }
                }
                Err((name, msg))
            }
        };
        if replies.send(reply).is_err() {
            return;
        }
    }
}

/// Rounds of `(worker, step)`: heads first, then tails whose head ran in an
/// earlier round; at most one step per worker per round.
fn schedule(slots: usize, workers: usize) -> Vec<Vec<(usize, Step)>> {
    let mut rounds = Vec::new();
    let mut next_head = 0;
    let mut next_tail = 0;
    let mut heads_done = 0; // heads finished before the current round
    while next_tail < slots {
        let mut round = Vec::new();
        while round.len() < workers && next_head < slots {
            round.push((round.len(), Step::Head(next_head)));
            next_head += 1;
        }
        while round.len() < workers && next_tail < heads_done {
            round.push((round.len(), Step::Tail(next_tail)));
            next_tail += 1;
        }
        heads_done = next_head;
        rounds.push(round);
    }
    rounds
}

/// The split encoder: trunk heads and tails on worker threads, fusion on the caller.
pub(crate) struct ParallelEncoder {
    workers: Vec<Worker>,
    rounds: Vec<Vec<(usize, Step)>>,
    /// Per image slot `[1, 3, crop, crop]` head input.
    cameras: Vec<Arc<Tensor>>,
    mids: Vec<Option<Arc<Tensor>>>,
    tokens: Vec<Option<Arc<Tensor>>>,
    fusion: TypedSimpleState,
    /// The trunk plans the workers run (kept for [`Self::kernel_uses`]).
    trunk_plans: [Plan; 2],
}

impl ParallelEncoder {
    /// Spawns `workers` threads (each builds its states from `head` and `tail`,
    /// which must use the single-thread executor) and the fusion state.
    pub(crate) fn new(
        head: Plan,
        tail: Plan,
        fusion: &Plan,
        slots: usize,
        crop_px: usize,
        workers: usize,
    ) -> Result<Self, PerceptionError> {
        // At most one job per worker per round, and rounds track sends in a
        // fixed array of MAX_WORKERS flags.
        let workers = workers.clamp(1, slots.clamp(1, MAX_WORKERS));
        let fusion = fusion
            .spawn()
            .map_err(|e| PerceptionError::run(FUSION, e))?;
        let mut pool = Vec::with_capacity(workers);
        for w in 0..workers {
            let (job_tx, job_rx) = sync_channel::<Job>(1);
            let (reply_tx, reply_rx) = sync_channel::<Reply>(1);
            let (h, t) = (head.clone(), tail.clone());
            let handle = std::thread::Builder::new()
                .name(format!("neat-trunk-{w}"))
                .spawn(move || worker_main(h, t, job_rx, reply_tx))
                .map_err(|e| PerceptionError::run(HEAD, format!("cannot spawn worker: {e}")))?;
            pool.push(Worker {
                jobs: Some(job_tx),
                replies: reply_rx,
                handle: Some(handle),
            });
        }
        let mut enc = Self {
            workers: pool,
            rounds: schedule(slots, workers),
            cameras: (0..slots)
                .map(|_| {
                    // Tensor::zero only fails for non-numeric datum types.
                    Arc::new(Tensor::zero::<f32>(&[1, 3, crop_px, crop_px]).expect("f32 zeros"))
                })
                .collect(),
            mids: vec![None; slots],
            tokens: vec![None; slots],
            fusion,
            trunk_plans: [head.clone(), tail.clone()],
        };
        // Each worker reports whether its states could be built.
        for w in &mut enc.workers {
            match w.replies.recv() {
                Ok(Ok(_)) => {}
                Ok(Err((graph, msg))) => return Err(PerceptionError::run(graph, msg)),
                Err(_) => return Err(PerceptionError::run(HEAD, "worker exited at start-up")),
            }
        }
        Ok(enc)
    }

    /// The matrix-product kernels of the trunk head, tail and fusion plans.
    pub(crate) fn kernel_uses(&self) -> Vec<crate::kernels::KernelUse> {
        let [head, tail] = &self.trunk_plans;
        let mut uses = crate::kernels::kernel_uses(ENCODER_HEAD_FILE, head.model());
        uses.extend(crate::kernels::kernel_uses(ENCODER_TAIL_FILE, tail.model()));
        uses.extend(crate::kernels::kernel_uses(
            ENCODER_FUSION_FILE,
            self.fusion.model(),
        ));
        uses
    }

    /// Number of worker threads.
    pub(crate) fn workers(&self) -> usize {
        self.workers.len()
    }

    /// Runs the encoder on `images` (`[S][3][crop][crop]`, 0..255, slot order)
    /// and `velocity` (`[1]`); returns `features`.
    pub(crate) fn run(
        &mut self,
        images: &[f32],
        velocity: &Arc<Tensor>,
    ) -> Result<TValue, PerceptionError> {
        let slots = self.cameras.len();
        if !images.len().is_multiple_of(slots.max(1)) {
            return Err(PerceptionError::run(HEAD, "image buffer size mismatch"));
        }
        let plane = images.len() / slots;
        for (cam, src) in self.cameras.iter_mut().zip(images.chunks_exact(plane)) {
            let t = Arc::make_mut(cam);
            // SAFETY: created above as a plain host f32 tensor of `plane` values.
            let dst = unsafe { t.as_slice_mut_unchecked::<f32>() };
            if dst.len() != src.len() {
                return Err(PerceptionError::run(HEAD, "image slot size mismatch"));
            }
            dst.copy_from_slice(src);
        }
        self.mids.iter_mut().for_each(|m| *m = None);
        self.tokens.iter_mut().for_each(|t| *t = None);
        for r in 0..self.rounds.len() {
            self.round(r)?;
        }
        let mut inputs: TVec<TValue> = TVec::with_capacity(slots + 1);
        for t in self.tokens.iter_mut() {
            let t = t
                .take()
                .ok_or_else(|| PerceptionError::run(TAIL, "missing tail output"))?;
            inputs.push(TValue::from_const(t));
        }
        inputs.push(TValue::from_const(velocity.clone()));
        let mut outs = self
            .fusion
            .run(inputs)
            .map_err(|e| PerceptionError::run(FUSION, e))?;
        if outs.is_empty() {
            return Err(PerceptionError::run(FUSION, "no output"));
        }
        Ok(outs.swap_remove(0))
    }

    fn round(&mut self, r: usize) -> Result<(), PerceptionError> {
        let mut first_err: Option<PerceptionError> = None;
        let mut sent = [false; MAX_WORKERS];
        for (i, &(w, step)) in self.rounds[r].iter().enumerate() {
            let (input, name) = match step {
                Step::Head(s) => (Some(self.cameras[s].clone()), HEAD),
                Step::Tail(s) => (self.mids[s].take(), TAIL),
            };
            let Some(input) = input else {
                first_err.get_or_insert(PerceptionError::run(TAIL, "missing head output"));
                continue;
            };
            let ok = self.workers[w]
                .jobs
                .as_ref()
                .is_some_and(|tx| tx.send(Job::Run(step, input)).is_ok());
            if ok {
                sent[i] = true;
            } else {
                first_err.get_or_insert(PerceptionError::run(name, "worker thread is gone"));
            }
        }
        for (i, &(w, step)) in self.rounds[r].iter().enumerate() {
            if !sent[i] {
                continue;
            }
            let name = match step {
                Step::Head(_) => HEAD,
                Step::Tail(_) => TAIL,
            };
            match self.workers[w].replies.recv() {
                Ok(Ok(t)) => match step {
                    Step::Head(s) => self.mids[s] = Some(t),
                    Step::Tail(s) => self.tokens[s] = Some(t),
                },
                Ok(Err((graph, msg))) => {
                    first_err.get_or_insert(PerceptionError::run(graph, msg));
                }
                Err(_) => {
                    self.workers[w].jobs = None;
                    first_err.get_or_insert(PerceptionError::run(
                        name,
                        "worker thread exited without a result",
                    ));
                }
            }
        }
        match first_err {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    #[cfg(test)]
    fn send_test_job(&mut self, w: usize, job: Job) {
        if let Some(tx) = self.workers[w].jobs.as_ref() {
            let _ = tx.send(job);
        }
    }
}

impl Drop for ParallelEncoder {
    fn drop(&mut self) {
        for w in &mut self.workers {
            // Closing the job channel ends the worker's loop.
            w.jobs = None;
        }
        for w in &mut self.workers {
            if let Some(h) = w.handle.take() {
                let _ = h.join();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_three_cameras_two_workers() {
        use Step::*;
        assert_eq!(
            schedule(3, 2),
            vec![
                vec![(0, Head(0)), (1, Head(1))],
                vec![(0, Head(2)), (1, Tail(0))],
                vec![(0, Tail(1)), (1, Tail(2))],
            ]
        );
    }

    #[test]
    fn schedule_runs_every_step_once_after_its_head() {
        for slots in 1..=12 {
            for workers in 1..=4 {
                let rounds = schedule(slots, workers);
                let mut head_round = vec![None; slots];
                let mut tails = vec![0; slots];
                for (r, round) in rounds.iter().enumerate() {
                    assert!(round.len() <= workers);
                    let mut ws: Vec<usize> = round.iter().map(|(w, _)| *w).collect();
                    ws.dedup();
                    assert_eq!(ws.len(), round.len(), "one step per worker per round");
                    for &(w, step) in round {
                        assert!(w < workers);
                        match step {
                            Step::Head(s) => {
                                assert!(head_round[s].is_none());
                                head_round[s] = Some(r);
                            }
                            Step::Tail(s) => {
                                assert!(head_round[s].is_some_and(|h| h < r));
                                tails[s] += 1;
                            }
                        }
                    }
                }
                assert!(
                    tails.iter().all(|&n| n == 1),
                    "{slots} slots {workers} workers"
                );
                // No idle slot beyond the dependency of the last tail.
                assert!(rounds.len() <= (2 * slots).div_ceil(workers) + 1);
            }
        }
    }

    mod model {
        use super::super::*;
        use crate::graph::{build_split_plans, SplitPlans, VerifiedGraphs};
        use neat_export::export::{export_from, WeightsInput};
        use neat_export::ExportOptions;
        use neat_models::NeatConfig;
        use tract_linalg::multithread::Executor;

        /// A small seeded model (crop 64, 2x2 anchors) so the test is quick.
        fn small_model() -> (tempfile::TempDir, NeatConfig) {
            let cfg = NeatConfig {
                crop_px: 64,
                vert_anchors: 2,
                horz_anchors: 2,
                ..NeatConfig::default()
            };
            let dir = tempfile::tempdir().unwrap();
            let opts = ExportOptions {
                verify_with_tract: false,
                ..ExportOptions::default()
            };
            export_from(&WeightsInput::Seed(3), &cfg, &dir.path().join("m"), opts).unwrap();
            (dir, cfg)
        }

        fn encoder(dir: &std::path::Path, cfg: &NeatConfig) -> ParallelEncoder {
            let m = neat_models::Manifest::load_verified(dir).unwrap();
            let SplitPlans { head, tail, fusion } = build_split_plans(
                &mut VerifiedGraphs::read(dir, &m, |_| true).unwrap(),
                &m.contract,
                &Executor::SingleThread,
                &crate::tuning::TrunkChoice::export_default(&m),
            )
            .unwrap();
            ParallelEncoder::new(head, tail, &fusion, cfg.num_images(), 64, 2).unwrap()
        }

        fn inputs(cfg: &NeatConfig) -> (Vec<f32>, Arc<Tensor>) {
            let n = cfg.num_images() * 3 * 64 * 64;
            let images = (0..n).map(|i| ((i * 7) % 255) as f32).collect();
            (images, Arc::new(tensor1(&[3.0f32])))
        }

        fn vals(t: &TValue) -> Vec<u32> {
            let v = t.to_plain_array_view::<f32>().unwrap();
            v.iter().map(|x| x.to_bits()).collect()
        }

        #[test]
        fn panic_and_dead_worker_are_errors_not_hangs() {
            let (dir, cfg) = small_model();
            let dir = dir.path().join("m");
            let mut enc = encoder(&dir, &cfg);
            let (images, v) = inputs(&cfg);
            let good = enc.run(&images, &v).unwrap();
            let again = enc.run(&images, &v).unwrap();
            assert_eq!(vals(&good), vals(&again), "bit-identical run to run");

            // A panic inside a job: reported with the graph name, worker recovers.
            enc.send_test_job(0, Job::Panic);
            let reply = enc.workers[0].replies.recv().unwrap();
            let (graph, msg) = reply.unwrap_err();
            assert_eq!(graph, HEAD);
            assert!(msg.contains("panicked"), "{msg}");
            let after = enc.run(&images, &v).unwrap();
            assert_eq!(vals(&after), vals(&good));

            // A worker thread that is gone: every frame errors, none hangs.
            enc.send_test_job(1, Job::Exit);
            for _ in 0..2 {
                let e = enc.run(&images, &v).unwrap_err();
                let text = e.to_string();
                assert!(text.contains("encoder"), "{text}");
                assert!(text.contains("worker thread"), "{text}");
            }
            drop(enc); // joins the remaining worker
        }
    }
}
