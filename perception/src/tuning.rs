//! The tuning file `tuning.json` next to a model: which convolution form
//! each split-encoder trunk stage runs in, and at which thread counts the
//! encoder runs as one graph instead, chosen by `neat-rt tune` from
//! measurements on the machine that runs it ([`crate::tune`]).
//!
//! The fastest form depends on the CPU (its vector extensions decide tract's
//! kernels) and on tract's version (its kernels and optimiser), and it is
//! only meaningful for the model it was measured on. A tuning file is
//! therefore keyed by the machine's [`CpuSignature`], the tract release and
//! the SHA-256 of the model's `manifest.json` (which holds the hash of every
//! graph); a file whose key differs from the loading machine's, or that
//! names a form the model does not list, is ignored with the reason
//! ([`lookup`]) and the model runs in the export's own forms. Every form
//! computes the same function within f32 rounding (the golden tolerance),
//! so a tuning changes the frame time, not the outputs' contract.

use crate::kernels::TRACT_VERSION;
use neat_models::contract::{ENCODER_HEAD_FILE, ENCODER_TAIL_FILE, MANIFEST_FILE};
use neat_models::manifest::{sha256_file, write_atomic, ManifestError};
use neat_models::Manifest;
use serde::{Deserialize, Serialize};
use std::io::Read;
use std::path::{Path, PathBuf};

/// File name of the tuning file inside a model directory.
pub const TUNING_FILE: &str = "tuning.json";
/// Format version of the tuning file this crate reads and writes.
pub const TUNING_FORMAT: u32 = 2;
/// Largest tuning file read, bytes (a real one is a few KiB).
pub const MAX_TUNING_BYTES: u64 = 64 * 1024;

/// `/proc/cpuinfo` flag prefixes that can change tract's kernel choice
/// (x86 vector and matrix extensions, Arm SIMD, half precision, SVE, dot products).
const KERNEL_FLAG_PREFIXES: &[&str] = &[
    "avx", "fma", "f16c", "sse4", "amx", "asimd", "fphp", "sve", "sme", "i8mm", "bf16",
];
/// Flags a prefix catches that say nothing about kernels (x86 `smep`:
/// supervisor-mode execution prevention, not Arm's SME).
const NOT_KERNEL_FLAGS: &[&str] = &["smep"];

/// The CPU as far as tract's kernel choice can tell machines apart.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CpuSignature {
    /// `std::env::consts::ARCH` (`x86_64`, `aarch64`).
    pub arch: String,
    /// `vendor_id` on x86, `CPU implementer` on Arm.
    pub vendor: String,
    /// `model name` on x86, `CPU part` on Arm.
    pub model: String,
    /// The kernel-relevant flags ([`kernel_flags`]), sorted.
    pub flags: Vec<String>,
}

impl CpuSignature {
    /// This machine's signature (`/proc/cpuinfo`; `unknown` fields where unreadable).
    pub fn detect() -> Self {
        let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        Self::from_cpuinfo(&info, std::env::consts::ARCH)
    }

    /// The signature described by a `/proc/cpuinfo` text.
    pub fn from_cpuinfo(cpuinfo: &str, arch: &str) -> Self {
        let value = |keys: &[&str]| {
            keys.iter()
                .find_map(|k| cpuinfo_value(cpuinfo, k))
                .unwrap_or_else(|| "unknown".to_string())
        };
        Self {
            arch: arch.to_string(),
            vendor: value(&["vendor_id", "CPU implementer"]),
            model: value(&["model name", "CPU part"]),
            flags: kernel_flags(cpuinfo),
        }
    }

    /// One line: `vendor model (arch; flags)`.
    pub fn describe(&self) -> String {
        format!(
            "{} {} ({}; {})",
            self.vendor,
            self.model,
            self.arch,
            self.flags.join(" ")
        )
    }
}

/// The first `/proc/cpuinfo` value of `key` (`None` where absent).
pub fn cpuinfo_value(cpuinfo: &str, key: &str) -> Option<String> {
    cpuinfo
        .lines()
        .filter_map(|l| l.split_once(':'))
        .find(|(k, _)| k.trim() == key)
        .map(|(_, v)| v.trim().to_string())
}

/// The CPU's vector and matrix extensions that decide kernel choice (x86
/// `flags`, Arm `Features`), sorted.
pub fn kernel_flags(cpuinfo: &str) -> Vec<String> {
    let all = cpuinfo_value(cpuinfo, "flags")
        .or_else(|| cpuinfo_value(cpuinfo, "Features"))
        .unwrap_or_default();
    let mut flags: Vec<String> = all
        .split_whitespace()
        .filter(|f| KERNEL_FLAG_PREFIXES.iter().any(|p| f.starts_with(p)))
        .filter(|f| !NOT_KERNEL_FLAGS.contains(f))
        .map(str::to_string)
        .collect();
    flags.sort();
    flags.dedup();
    flags
}

/// Min, median and max of repeated runs, ms.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Timing {
    /// Timed runs.
    pub runs: usize,
    /// Fastest run.
    pub min_ms: f64,
    /// Median run (the mean of the middle two for an even count).
    pub median_ms: f64,
    /// Slowest run.
    pub max_ms: f64,
}

impl Timing {
    /// The statistics of `ms` (sorted in place); `None` when empty.
    pub fn of(ms: &mut [f64]) -> Option<Self> {
        if ms.is_empty() {
            return None;
        }
        ms.sort_by(f64::total_cmp);
        let n = ms.len();
        let median_ms = if n % 2 == 1 {
            ms[n / 2]
        } else {
            (ms[n / 2 - 1] + ms[n / 2]) / 2.0
        };
        Some(Self {
            runs: n,
            min_ms: ms[0],
            median_ms,
            max_ms: ms[n - 1],
        })
    }
}

/// One measured form of one trunk stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageCandidate {
    /// The conv form (`direct`, `winograd`, `winograd4`).
    pub form: String,
    /// The graph file it was read from.
    pub file: String,
    /// One camera's stage on one thread.
    pub timing: Timing,
    /// Largest absolute difference of its output from the export's own form's
    /// on the same input (f32 rounding only: the forms are one function).
    pub max_abs_diff: f32,
}

/// Frame times at one thread count: the split encoder in the chosen forms
/// and in the export's own, and the encoder as one graph.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameCandidate {
    /// `threads` of [`crate::PerceptionOptions`].
    pub threads: usize,
    /// Whole frames (preprocess, encoder, field, decode), the split encoder
    /// in the chosen forms.
    pub tuned: Timing,
    /// The same frames in the export's own forms, interleaved with `tuned`
    /// (the same figures when the chosen forms are the export's own).
    pub default: Timing,
    /// The same frames with the encoder as one graph (`encoder.onnx`, all
    /// cameras as one batch on the `threads`-thread executor), interleaved
    /// with the others.
    pub whole: Timing,
}

impl FrameCandidate {
    /// Whether the one-graph encoder's median frame beat the tuned split
    /// encoder's at this thread count.
    pub fn whole_is_faster(&self) -> bool {
        self.whole.median_ms < self.tuned.median_ms
    }

    /// The faster of the tuned split and the one-graph encoder's frames.
    pub fn best(&self) -> Timing {
        if self.whole_is_faster() {
            self.whole
        } else {
            self.tuned
        }
    }
}

/// The contents of `tuning.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tuning {
    /// [`TUNING_FORMAT`].
    pub format: u32,
    /// The machine it was measured on.
    pub cpu: CpuSignature,
    /// The tract release it was measured with.
    pub tract_version: String,
    /// SHA-256 of the model's `manifest.json` when it was measured.
    pub model_sha256: String,
    /// Conv form of the trunk head (`encoder_head.onnx`: stem, `layer1`, `layer2`).
    pub head_form: String,
    /// Conv form of the trunk tail (`encoder_tail.onnx`: `layer3`, `layer4`, pool).
    pub tail_form: String,
    /// The thread count with the fastest frame in the chosen forms, either
    /// encoder layout (advice: the callers' own thread setting stays in force).
    pub threads: usize,
    /// The measured head forms, fastest median first.
    pub head_candidates: Vec<StageCandidate>,
    /// The measured tail forms, fastest median first.
    pub tail_candidates: Vec<StageCandidate>,
    /// Whole frames per thread count.
    pub frames: Vec<FrameCandidate>,
}

/// The trunk graph files a perception engine runs.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct TrunkChoice {
    /// Conv form of the trunk head.
    pub head_form: String,
    /// Its graph file.
    pub head_file: String,
    /// Conv form of the trunk tail.
    pub tail_form: String,
    /// Its graph file.
    pub tail_file: String,
}

impl TrunkChoice {
    /// The export's own forms (the plain `encoder_head.onnx`, `encoder_tail.onnx`).
    pub fn export_default(manifest: &Manifest) -> Self {
        let form = manifest.exporter.conv_form.clone();
        Self {
            head_form: form.clone(),
            head_file: ENCODER_HEAD_FILE.to_string(),
            tail_form: form,
            tail_file: ENCODER_TAIL_FILE.to_string(),
        }
    }

    /// The files of `head_form` and `tail_form`, or the reason the manifest
    /// does not list one of them.
    pub fn of_forms(manifest: &Manifest, head_form: &str, tail_form: &str) -> Result<Self, String> {
        let find = |trunk: &str, form: &str| {
            let forms = manifest.trunk_forms(trunk);
            forms
                .iter()
                .find(|(f, _)| f == form)
                .map(|(_, file)| file.clone())
                .ok_or_else(|| {
                    let listed: Vec<&str> = forms.iter().map(|(f, _)| f.as_str()).collect();
                    format!("the model lists {trunk} in the conv forms {listed:?}, not `{form}`")
                })
        };
        Ok(Self {
            head_file: find(ENCODER_HEAD_FILE, head_form)?,
            tail_file: find(ENCODER_TAIL_FILE, tail_form)?,
            head_form: head_form.to_string(),
            tail_form: tail_form.to_string(),
        })
    }
}

/// What [`lookup`] found next to a model.
#[derive(Debug, Clone, PartialEq)]
pub enum TuningLookup {
    /// No `tuning.json`.
    Absent,
    /// A tuning valid for this machine, tract and model, with its files.
    Valid(Box<Tuning>, TrunkChoice),
    /// A `tuning.json` that does not apply here; the reason names why.
    Ignored(String),
}

/// The tuning in use by a loaded engine, for reports.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct TuningReport {
    /// `applied`, `absent`, `ignored` or `not_asked` (loaded without tuning).
    pub status: &'static str,
    /// The tuning file looked at.
    pub file: String,
    /// Why a file was ignored.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// The trunk forms the engine runs (the export's own unless applied).
    pub head_form: String,
    /// See `head_form`.
    pub tail_form: String,
    /// The thread count the tuning measured fastest (applied only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tuned_threads: Option<usize>,
    /// How the encoder runs: `split` (per-camera trunks on workers, in
    /// `head_form` / `tail_form`) or `whole` (`encoder.onnx` as one graph, in
    /// the export's own form; chosen where the tuning measured it faster at
    /// the engine's thread count, or asked for).
    pub encoder: &'static str,
}

impl TuningReport {
    /// One line for a start-up log: `applied FILE: encoder split, trunk head
    /// F, tail F`, `ignored FILE (reason): ...`, `none at FILE: ...` (or the
    /// status when no tuning was asked for).
    pub fn describe(&self) -> String {
        let forms = format!(
            "encoder {}, trunk head {}, tail {}",
            self.encoder, self.head_form, self.tail_form
        );
        match (self.status, &self.reason) {
            ("applied", _) => format!("applied {}: {forms}", self.file),
            (_, Some(reason)) => format!("ignored {} ({reason}): {forms}", self.file),
            ("absent", _) => format!("none at {}: {forms}", self.file),
            (status, _) => format!("{status}: {forms}"),
        }
    }
}

/// SHA-256 of the model's `manifest.json` (the key a tuning is measured for).
pub fn model_sha256(dir: &Path) -> Result<String, ManifestError> {
    sha256_file(&dir.join(MANIFEST_FILE))
}

/// Path of the tuning file of model directory `dir`.
pub fn tuning_path(dir: &Path) -> PathBuf {
    dir.join(TUNING_FILE)
}

impl Tuning {
    /// Whether the encoder should run as one graph at `threads` threads: only
    /// where that thread count was measured and the one-graph encoder's
    /// median frame was the faster; the split encoder otherwise.
    pub fn whole_encoder_at(&self, threads: usize) -> bool {
        self.frames
            .iter()
            .find(|f| f.threads == threads)
            .is_some_and(FrameCandidate::whole_is_faster)
    }

    /// Pretty JSON.
    pub fn to_json(&self) -> String {
        // Plain data with string keys: serialising cannot fail.
        serde_json::to_string_pretty(self).expect("tuning serialises")
    }

    /// Writes `dir/tuning.json` atomically (temporary file, fsync, rename).
    pub fn save(&self, dir: &Path) -> Result<PathBuf, ManifestError> {
        let path = tuning_path(dir);
        write_atomic(&path, self.to_json().as_bytes())?;
        Ok(path)
    }

    /// Why this tuning does not apply to a machine with `cpu`, tract
    /// `tract_version` and a model whose manifest hashes to `model_sha256`
    /// and lists `manifest`'s graphs; `Ok` with the files when it does.
    pub fn check(
        &self,
        cpu: &CpuSignature,
        tract_version: &str,
        model_sha256: &str,
        manifest: &Manifest,
    ) -> Result<TrunkChoice, String> {
        if self.format != TUNING_FORMAT {
            return Err(format!(
                "format {}, this build reads format {TUNING_FORMAT}",
                self.format
            ));
        }
        if &self.cpu != cpu {
            return Err(format!(
                "measured on another CPU: {}; this machine: {}",
                self.cpu.describe(),
                cpu.describe()
            ));
        }
        if self.tract_version != tract_version {
            return Err(format!(
                "measured with tract {}, this build runs tract {tract_version}",
                self.tract_version
            ));
        }
        if self.model_sha256 != model_sha256 {
            return Err(format!(
                "measured for another model: manifest SHA-256 {}, this model's {model_sha256}",
                self.model_sha256
            ));
        }
        TrunkChoice::of_forms(manifest, &self.head_form, &self.tail_form)
    }
}

/// Reads `dir/tuning.json` and checks it against this machine, this tract
/// and the model (`manifest`, already loaded from `dir`).
pub fn lookup(dir: &Path, manifest: &Manifest) -> TuningLookup {
    let path = tuning_path(dir);
    let text = match read_bounded(&path) {
        Ok(Some(text)) => text,
        Ok(None) => return TuningLookup::Absent,
        Err(reason) => return TuningLookup::Ignored(reason),
    };
    let tuning: Tuning = match serde_json::from_str(&text) {
        Ok(t) => t,
        Err(e) => return TuningLookup::Ignored(format!("malformed: {e}")),
    };
    let hash = match model_sha256(dir) {
        Ok(h) => h,
        Err(e) => return TuningLookup::Ignored(format!("cannot hash the manifest: {e}")),
    };
    match tuning.check(&CpuSignature::detect(), TRACT_VERSION, &hash, manifest) {
        Ok(choice) => TuningLookup::Valid(Box::new(tuning), choice),
        Err(reason) => TuningLookup::Ignored(reason),
    }
}

/// The file's text, `None` when there is none; at most [`MAX_TUNING_BYTES`].
fn read_bounded(path: &Path) -> Result<Option<String>, String> {
    let f = match std::fs::File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(format!("cannot read: {e}")),
    };
    let bytes = f.metadata().map_err(|e| format!("cannot read: {e}"))?.len();
    if bytes > MAX_TUNING_BYTES {
        return Err(format!(
            "{bytes} bytes exceeds the limit of {MAX_TUNING_BYTES} bytes (MAX_TUNING_BYTES)"
        ));
    }
    let mut text = String::new();
    f.take(MAX_TUNING_BYTES)
        .read_to_string(&mut text)
        .map_err(|e| format!("cannot read: {e}"))?;
    Ok(Some(text))
}

#[cfg(test)]
mod tests {
    use super::*;
    use neat_models::manifest::{sha256_hex, trunk_form_file, Exporter, GraphFile, WeightsSource};
    use neat_models::manifest::{GRAPH_FILES, TRUNK_FILES};
    use neat_models::NeatConfig;

    const X86: &str = "vendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC\n\
                       flags\t\t: fpu sse sse2 ssse3 fma sse4_1 sse4_2 avx f16c avx2 smep sha_ni\n";

    /// A model directory with dummy graphs: the export's own form `winograd`
    /// and the trunks also in `direct`.
    fn model(dir: &Path) -> Manifest {
        let mut files: Vec<String> = GRAPH_FILES.iter().map(|f| f.to_string()).collect();
        files.extend(TRUNK_FILES.iter().map(|t| trunk_form_file(t, "direct")));
        let graphs = files
            .iter()
            .map(|f| {
                std::fs::write(dir.join(f), f.as_bytes()).unwrap();
                GraphFile {
                    file: f.clone(),
                    sha256: sha256_hex(f.as_bytes()),
                    bytes: f.len() as u64,
                }
            })
            .collect();
        let m = Manifest::new(
            Exporter {
                name: "test".into(),
                version: "0".into(),
                field_form: "factored".into(),
                conv_form: "winograd".into(),
            },
            NeatConfig::default(),
            graphs,
            WeightsSource::Seed { seed: 1 },
        );
        write_atomic(&dir.join(MANIFEST_FILE), m.to_json().as_bytes()).unwrap();
        Manifest::load_verified(dir).unwrap()
    }

    fn timing() -> Timing {
        Timing::of(&mut [3.0, 1.0, 2.0]).unwrap()
    }

    fn tuning(dir: &Path) -> Tuning {
        Tuning {
            format: TUNING_FORMAT,
            cpu: CpuSignature::detect(),
            tract_version: TRACT_VERSION.to_string(),
            model_sha256: model_sha256(dir).unwrap(),
            head_form: "direct".into(),
            tail_form: "winograd".into(),
            threads: 2,
            head_candidates: vec![StageCandidate {
                form: "direct".into(),
                file: trunk_form_file(ENCODER_HEAD_FILE, "direct"),
                timing: timing(),
                max_abs_diff: 1e-6,
            }],
            tail_candidates: vec![],
            frames: vec![FrameCandidate {
                threads: 2,
                tuned: timing(),
                default: timing(),
                whole: Timing::of(&mut [4.0]).unwrap(),
            }],
        }
    }

    fn ignored(dir: &Path, m: &Manifest) -> String {
        match lookup(dir, m) {
            TuningLookup::Ignored(reason) => reason,
            other => panic!("expected an ignored tuning, got {other:?}"),
        }
    }

    #[test]
    fn timing_statistics() {
        let t = Timing::of(&mut [4.0, 1.0, 3.0, 2.0]).unwrap();
        assert_eq!(
            (t.runs, t.min_ms, t.median_ms, t.max_ms),
            (4, 1.0, 2.5, 4.0)
        );
        assert_eq!(timing().median_ms, 2.0);
        assert!(Timing::of(&mut []).is_none());
    }

    #[test]
    fn the_whole_encoder_only_where_it_was_measured_faster() {
        let dir = tempfile::tempdir().unwrap();
        model(dir.path());
        let mut t = tuning(dir.path());
        // At 2 threads the split frames (median 2 ms) beat the whole (4 ms).
        assert!(!t.whole_encoder_at(2));
        assert_eq!(t.frames[0].best(), timing());
        t.frames[0].whole = Timing::of(&mut [1.5]).unwrap();
        assert!(t.whole_encoder_at(2));
        assert_eq!(t.frames[0].best().median_ms, 1.5);
        // A tie keeps the split encoder; an unmeasured thread count too.
        t.frames[0].whole = timing();
        assert!(!t.whole_encoder_at(2));
        t.frames[0].whole = Timing::of(&mut [0.5]).unwrap();
        assert!(!t.whole_encoder_at(1));
        assert!(!t.whole_encoder_at(3));
    }

    #[test]
    fn cpu_signature_of_x86_and_arm_cpuinfo() {
        let x86 = CpuSignature::from_cpuinfo(X86, "x86_64");
        assert_eq!(x86.vendor, "AuthenticAMD");
        assert_eq!(x86.model, "AMD EPYC");
        assert_eq!(
            x86.flags,
            ["avx", "avx2", "f16c", "fma", "sse4_1", "sse4_2"]
        );
        let arm = "CPU implementer\t: 0x41\nCPU part\t: 0xd42\nFeatures\t: fp asimd asimdhp fphp sve sme i8mm\n";
        let arm = CpuSignature::from_cpuinfo(arm, "aarch64");
        assert_eq!((arm.vendor.as_str(), arm.model.as_str()), ("0x41", "0xd42"));
        assert_eq!(
            arm.flags,
            ["asimd", "asimdhp", "fphp", "i8mm", "sme", "sve"]
        );
        assert_eq!(CpuSignature::from_cpuinfo("", "x86_64").vendor, "unknown");
    }

    #[test]
    fn round_trip_and_a_valid_file_applies() {
        let dir = tempfile::tempdir().unwrap();
        let m = model(dir.path());
        assert_eq!(lookup(dir.path(), &m), TuningLookup::Absent);
        let t = tuning(dir.path());
        let path = t.save(dir.path()).unwrap();
        assert_eq!(path, dir.path().join(TUNING_FILE));
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(serde_json::from_str::<Tuning>(&text).unwrap(), t);
        // No temporary is left behind by the atomic write.
        let names: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(!names.iter().any(|n| n.contains(".tmp-")), "{names:?}");
        // The tuning file is not an ONNX file: the manifest still loads.
        Manifest::load_verified(dir.path()).unwrap();
        match lookup(dir.path(), &m) {
            TuningLookup::Valid(found, choice) => {
                assert_eq!(*found, t);
                assert_eq!(choice.head_file, "encoder_head.direct.onnx");
                assert_eq!(choice.tail_file, ENCODER_TAIL_FILE);
                assert_eq!(choice.tail_form, "winograd");
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn foreign_cpu_stale_tract_other_model_and_malformed_files_are_ignored_by_reason() {
        let dir = tempfile::tempdir().unwrap();
        let m = model(dir.path());
        let base = tuning(dir.path());

        let foreign_cpu = CpuSignature::from_cpuinfo(
            "vendor_id : GenuineIntel\nmodel name : Intel Xeon\nflags : avx2 fma avx512f amx_bf16\n",
            "x86_64",
        );
        // What is changed, and the words the reason must hold.
        type Edit<'a> = (&'a dyn Fn(&mut Tuning), &'a [&'a str]);
        let edits: [Edit<'_>; 5] = [
            (
                &|t| t.cpu = foreign_cpu.clone(),
                &["another CPU", "Intel Xeon", "avx512f"],
            ),
            (
                &|t| t.tract_version = "0.21.0".into(),
                &["tract 0.21.0", TRACT_VERSION],
            ),
            (&|t| t.model_sha256 = "0".repeat(64), &["another model"]),
            (
                &|t| t.tail_form = "winograd4".into(),
                &["encoder_tail.onnx", "`winograd4`"],
            ),
            (&|t| t.format = 99, &["format 99"]),
        ];
        for (edit, words) in edits {
            let mut t = base.clone();
            edit(&mut t);
            t.save(dir.path()).unwrap();
            let r = ignored(dir.path(), &m);
            for w in words {
                assert!(r.contains(w), "{w:?} not in {r:?}");
            }
        }

        std::fs::write(tuning_path(dir.path()), b"{\"format\": 1, \"cpu\": ").unwrap();
        assert!(ignored(dir.path(), &m).starts_with("malformed"));
        std::fs::write(
            tuning_path(dir.path()),
            vec![b' '; MAX_TUNING_BYTES as usize + 1],
        )
        .unwrap();
        assert!(ignored(dir.path(), &m).contains("MAX_TUNING_BYTES"));

        // The same file is valid again once the model it names is back.
        base.save(dir.path()).unwrap();
        assert!(matches!(lookup(dir.path(), &m), TuningLookup::Valid(..)));
        // A re-export (another manifest) makes it stale.
        let mut edited = m.clone();
        edited.exporter.version = "1".into();
        write_atomic(&dir.path().join(MANIFEST_FILE), edited.to_json().as_bytes()).unwrap();
        assert!(ignored(dir.path(), &edited).contains("another model"));
    }
}
