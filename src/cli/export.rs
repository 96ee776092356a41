//! `neat-rt export`: writes `encoder.onnx`, `field.onnx` and `manifest.json`
//! from the official checkpoints, a safetensors file or a seeded init.

use anyhow::Context;
use neat_export::export::WeightsInput;
use neat_export::{export_model, ConvForm, ExportExtras, ExportOptions, FieldForm};
use neat_models::{NeatConfig, Precision};
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `neat-rt export`.
#[derive(clap::Args)]
pub struct Args {
    /// Official `best_encoder.pth` (with `--decoder-checkpoint`).
    #[arg(long, requires = "decoder_checkpoint", conflicts_with_all = ["safetensors", "seed"])]
    pub encoder_checkpoint: Option<PathBuf>,
    /// Official `best_decoder.pth` (with `--encoder-checkpoint`).
    #[arg(long, requires = "encoder_checkpoint")]
    pub decoder_checkpoint: Option<PathBuf>,
    /// One safetensors file with `encoder.<key>` / `decoder.<key>` tensors.
    #[arg(long, conflicts_with = "seed")]
    pub safetensors: Option<PathBuf>,
    /// Deterministic seeded weights (tests, benchmarks, demo).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Output model directory: created, or updated in place when it holds a
    /// previous export (the exporter's files are replaced, other files are
    /// kept, a symlink stays a symlink); any other non-empty directory is refused.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// NeatConfig TOML; official defaults otherwise.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override of `attention_iters` (unrolled attention iterations).
    #[arg(long)]
    pub attention_iters: Option<usize>,
    /// Also save the weight set as safetensors (official keys, `encoder.`/`decoder.` prefixes).
    #[arg(long)]
    pub save_weights: Option<PathBuf>,
    /// Field graph form: `factored` (default, fast) or `naive` (literal official structure).
    #[arg(long, default_value = "factored")]
    pub field_form: String,
    /// Encoder convolution form: `winograd` (default: Winograd F(2x2,3x3) for the
    /// stride-1 3x3 convolutions of `layer2`-`layer4`), `winograd4` (F(4x4,3x3) there)
    /// or `direct` (every conv one `Conv`).
    #[arg(long, default_value = "winograd")]
    pub conv_form: String,
    /// Also write the split encoder's trunk graphs in these conv forms
    /// (comma-separated, or `all`), as `encoder_head.<form>.onnx` and
    /// `encoder_tail.<form>.onnx`, for `neat-rt tune` to choose from per
    /// stage on the machine that runs them. Off by default: the F(4x4,3x3)
    /// tail holds 4x the weights of the direct one.
    #[arg(long, value_name = "FORMS")]
    pub trunk_forms: Option<String>,
    /// Skip loading and optimising the graphs in tract before committing the directory.
    #[arg(long)]
    pub no_verify: bool,
    /// Precision of the encoder trunks: `fp32` (default) or `int8` (needs
    /// `--calibration`; refused unless it meets the accuracy contract against fp32).
    #[arg(long, default_value = "fp32")]
    pub precision: String,
    /// Calibration frames of `--precision int8`: a recorded drive, a directory
    /// of rendered views (`plant --render-out`) or a file naming such directories.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Evaluation frames of `--precision int8` (same forms as `--calibration`);
    /// without it the calibration set's second half evaluates.
    #[arg(long, requires = "calibration")]
    pub evaluation: Option<PathBuf>,
}

fn load_config(args: &Args) -> anyhow::Result<NeatConfig> {
    let mut cfg = match &args.config {
        Some(p) => NeatConfig::from_file(p)?,
        None => NeatConfig::default(),
    };
    if let Some(n) = args.attention_iters {
        cfg.attention_iters = n;
    }
    cfg.validate()?;
    Ok(cfg)
}

/// Runs `neat-rt export`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = load_config(&args)?;
    let t0 = Instant::now();
    let field_form: FieldForm = args.field_form.parse()?;
    let conv_form: ConvForm = args.conv_form.parse()?;
    let trunk_forms = match args.trunk_forms.as_deref() {
        None => Vec::new(),
        Some("all") => neat_export::export::TRUNK_FORMS.to_vec(),
        Some(list) => list
            .split(',')
            .map(|f| f.trim().parse::<ConvForm>())
            .collect::<Result<Vec<_>, _>>()
            .context("--trunk-forms")?,
    };
    let precision: Precision = args
        .precision
        .parse()
        .map_err(|e: String| anyhow::anyhow!("--precision: {e}"))?;
    if precision == Precision::Int8 && args.calibration.is_none() {
        anyhow::bail!("--precision int8 needs --calibration DIR|FILE (frames to calibrate on)");
    }
    if precision == Precision::Fp32 && args.calibration.is_some() {
        anyhow::bail!("--calibration is for --precision int8");
    }
    if precision == Precision::Int8 && !trunk_forms.is_empty() {
        anyhow::bail!("--trunk-forms is for --precision fp32 (int8 trunks have one form)");
    }
    let input = match (
        &args.encoder_checkpoint,
        &args.decoder_checkpoint,
        &args.safetensors,
        args.seed,
    ) {
        (Some(e), Some(d), None, None) => WeightsInput::Checkpoints {
            encoder: e.clone(),
            decoder: d.clone(),
        },
        (None, None, Some(s), None) => WeightsInput::Safetensors(s.clone()),
        (None, None, None, Some(seed)) => WeightsInput::Seed(seed),
        _ => anyhow::bail!(
            "give exactly one weights source: --encoder-checkpoint E --decoder-checkpoint D, --safetensors W or --seed N"
        ),
    };
    let (weights, source) = input.load(&cfg)?;
    if args.out.is_none() && args.save_weights.is_none() {
        anyhow::bail!("nothing to do: give --out DIR and/or --save-weights FILE");
    }
    if let Some(out) = &args.out {
        let opts = ExportOptions {
            field_form,
            conv_form,
            verify_with_tract: !args.no_verify,
        };
        let manifest = match &args.calibration {
            Some(calibration) => crate::cli::export_int8::export_int8(
                &weights,
                source,
                &cfg,
                out,
                opts,
                crate::cli::export_int8::Int8Frames {
                    calibration,
                    evaluation: args.evaluation.as_deref(),
                    threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
                },
            ),
            None => {
                let extras = ExportExtras::TrunkForms(&trunk_forms);
                export_model(&weights, source, &cfg, out, opts, extras).map_err(Into::into)
            }
        }
        .with_context(|| format!("exporting to {}", out.display()))?;
        for g in &manifest.graphs {
            println!(
                "{} ({} bytes, sha256 {})",
                out.join(&g.file).display(),
                g.bytes,
                g.sha256
            );
        }
        println!(
            "attention_iters {}, field form {}, conv form {}, precision {}",
            cfg.attention_iters,
            field_form.as_str(),
            manifest.exporter.conv_form,
            manifest.precision
        );
        if let Some(q) = &manifest.quantization {
            println!(
                "int8 against fp32 on {}: {}",
                q.evaluation_source, q.figures
            );
        }
    }
    if let Some(p) = &args.save_weights {
        weights
            .save_safetensors(p)
            .with_context(|| format!("saving weights to {}", p.display()))?;
        let bytes = std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
        println!("weights {} ({} bytes)", p.display(), bytes);
    }
    println!("export time {:.2} s", t0.elapsed().as_secs_f64());
    Ok(())
}
