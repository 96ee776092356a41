//! Loading a model directory: the manifest and graphs verified, the trunk
//! forms chosen (the export's own, the model's tuning file, or named ones),
//! the plans and their states built.

use super::*;

/// Which trunk graphs a load asks for.
enum Trunks {
    /// The export's own forms.
    ExportDefault,
    /// The model's tuning file where valid, else the export's own forms.
    Tuned,
    /// These head and tail forms.
    Forms(String, String),
}

/// What the load asked for and the tuning chose: the trunk files to run, the
/// report of how they were chosen, and whether a valid tuning measured the
/// one-graph encoder faster at the engine's thread count.
struct TrunkPlan {
    choice: TrunkChoice,
    report: TuningReport,
    tuned_whole: bool,
}

/// The trunk files to run and the report of how they were chosen (the
/// report's `encoder` is settled by the caller).
fn choose_trunks(
    dir: &Path,
    manifest: &Manifest,
    trunks: Trunks,
    threads: usize,
) -> Result<TrunkPlan, PerceptionError> {
    let file = tuning::tuning_path(dir).display().to_string();
    let report = |status, reason, choice: &TrunkChoice, tuned_threads| TuningReport {
        status,
        file: file.clone(),
        reason,
        head_form: choice.head_form.clone(),
        tail_form: choice.tail_form.clone(),
        tuned_threads,
        encoder: "split",
    };
    let default = TrunkChoice::export_default(manifest);
    let mut tuned_whole = false;
    let (choice, report) = match trunks {
        Trunks::ExportDefault => {
            let r = report("not_asked", None, &default, None);
            (default, r)
        }
        Trunks::Forms(head, tail) => {
            let choice = TrunkChoice::of_forms(manifest, &head, &tail).map_err(|message| {
                ManifestError::Invalid {
                    path: dir.join(MANIFEST_FILE).display().to_string(),
                    message,
                }
            })?;
            let r = report("forms_given", None, &choice, None);
            (choice, r)
        }
        Trunks::Tuned => match tuning::lookup(dir, manifest) {
            TuningLookup::Valid(t, choice) => {
                tuned_whole = t.whole_encoder_at(threads);
                let r = report("applied", None, &choice, Some(t.threads));
                (choice, r)
            }
            TuningLookup::Absent => {
                let r = report("absent", None, &default, None);
                (default, r)
            }
            TuningLookup::Ignored(reason) => {
                tracing::warn!("{file} ignored: {reason}; the export's own trunk forms are used");
                let r = report("ignored", Some(reason), &default, None);
                (default, r)
            }
        },
    };
    Ok(TrunkPlan {
        choice,
        report,
        tuned_whole,
    })
}

/// The I/O contract derived from the manifest's config, checked against the
/// manifest's copy; a disagreement is a contract error naming `manifest.json`.
pub(crate) fn checked_contract(
    dir: &Path,
    manifest: &Manifest,
) -> Result<ModelContract, PerceptionError> {
    manifest
        .contract_checked()
        .map_err(|message| PerceptionError::Contract {
            file: dir.join(MANIFEST_FILE).display().to_string(),
            message,
        })
}

impl Perception {
    /// Loads a model directory: the manifest is checked (config hash, the
    /// contract derived from its config, no unlisted ONNX file), every listed
    /// graph is verified (size and SHA-256), the graphs to run are parsed from
    /// the verified bytes and checked against the derived contract, shapes
    /// are fixed, and the plans and their states are built.
    /// The encoder runs as [`EncoderMode::Auto`] picks.
    pub fn load(dir: &Path, options: PerceptionOptions) -> Result<Self, PerceptionError> {
        Self::load_with_encoder(dir, options, EncoderMode::Auto)
    }

    /// As [`Perception::load`] with an explicit encoder mode; `Split` on a
    /// model directory without the split graphs is an error.
    pub fn load_with_encoder(
        dir: &Path,
        options: PerceptionOptions,
        mode: EncoderMode,
    ) -> Result<Self, PerceptionError> {
        Self::load_inner(dir, options, mode, Trunks::ExportDefault)
    }

    /// As [`Perception::load`], with the trunk forms of the model's
    /// `tuning.json` ([`crate::tuning`]) when it is valid for this machine,
    /// this tract and this model, and the encoder as one graph where that
    /// tuning measured it faster at `options.threads`; otherwise (none,
    /// stale, foreign or malformed, the reason in a `tracing` warning) the
    /// export's own forms, split. [`Perception::tuning`] says which applied.
    /// Outputs are the same function either way, within f32 rounding.
    pub fn load_tuned(dir: &Path, options: PerceptionOptions) -> Result<Self, PerceptionError> {
        Self::load_inner(dir, options, EncoderMode::Auto, Trunks::Tuned)
    }

    /// The split encoder with its trunk head in conv form `head_form` and
    /// its tail in `tail_form` (`direct`, `winograd`, `winograd4`: the forms
    /// the manifest lists, [`Manifest::trunk_forms`]); a form the model
    /// does not list is a manifest error naming the forms it has.
    pub fn load_with_trunk_forms(
        dir: &Path,
        options: PerceptionOptions,
        head_form: &str,
        tail_form: &str,
    ) -> Result<Self, PerceptionError> {
        let forms = Trunks::Forms(head_form.to_string(), tail_form.to_string());
        Self::load_inner(dir, options, EncoderMode::Split, forms)
    }

    fn load_inner(
        dir: &Path,
        options: PerceptionOptions,
        mode: EncoderMode,
        trunks: Trunks,
    ) -> Result<Self, PerceptionError> {
        let manifest = Manifest::load(dir)?;
        let cfg = manifest.config.clone();
        if cfg.scale != 1 {
            return Err(PerceptionError::Unsupported {
                field: "scale",
                value: cfg.scale.to_string(),
                reason: "only the official scale 1 (no resize before the crop) is implemented",
            });
        }
        if options.threads == 0 || options.threads > 64 {
            return Err(PerceptionError::Unsupported {
                field: "threads",
                value: options.threads.to_string(),
                reason: "must be in 1..=64",
            });
        }
        // The contract comes from the config; the manifest's copy only has to agree.
        let contract = checked_contract(dir, &manifest)?;
        let TrunkPlan {
            choice: trunks,
            report: mut tuning,
            tuned_whole,
        } = choose_trunks(dir, &manifest, trunks, options.threads)?;
        let split = match mode {
            EncoderMode::Auto => manifest.has_split_encoder() && !tuned_whole,
            EncoderMode::Whole => false,
            EncoderMode::Split => true,
        };
        if split && !manifest.has_split_encoder() {
            return Err(PerceptionError::Unsupported {
                field: "encoder",
                value: "split".into(),
                reason: "the model directory has no split encoder graphs (re-export it)",
            });
        }
        if !split {
            // `encoder.onnx` is in the export's own conv form.
            let own = &manifest.exporter.conv_form;
            tuning.encoder = "whole";
            tuning.head_form.clone_from(own);
            tuning.tail_form.clone_from(own);
        }
        // Every listed graph is verified, also those this mode does not run;
        // the ones it runs are parsed from the bytes that were hashed.
        let mut graphs = VerifiedGraphs::read(dir, &manifest, |f| {
            f == FIELD_FILE
                || if split {
                    f == ENCODER_FUSION_FILE || f == trunks.head_file || f == trunks.tail_file
                } else {
                    f == ENCODER_FILE
                }
        })?;
        let executor = if options.threads == 1 {
            Executor::SingleThread
        } else {
            Executor::multithread_with_name(options.threads, "neat-tract")
        };
        let enc_path = dir.join(ENCODER_FILE);
        let field_path = dir.join(FIELD_FILE);

        let encoder = if split {
            let plans = build_split_plans(&mut graphs, &contract, &executor, &trunks)?;
            Encoder::Split(crate::encoder_par::ParallelEncoder::new(
                plans.head,
                plans.tail,
                &plans.fusion,
                cfg.num_images(),
                cfg.crop_px as usize,
                options.threads,
            )?)
        } else {
            let enc_model = graphs.parse(ENCODER_FILE, &contract.encoder)?;
            let enc_plan =
                build_plan(&enc_model, &enc_path, &contract.encoder, 0, &executor, None)?;
            Encoder::Whole(spawn(&enc_plan, &enc_path)?)
        };

        let fresh_plan = plan_grid(&cfg);
        let light = light_grid(&cfg);
        let q_plan = fresh_plan.len();
        let q_light = light.len();
        let field_model = graphs.parse(FIELD_FILE, &contract.field)?;
        let full_plan = build_plan(
            &field_model,
            &field_path,
            &contract.field,
            q_plan + q_light,
            &executor,
            Some(HOT_FIELD_OUTPUTS),
        )?;
        let field_full = spawn(&full_plan, &field_path)?;
        let field_plan = if cfg.plan_iters > 1 {
            let p = build_plan(
                &field_model,
                &field_path,
                &contract.field,
                q_plan,
                &executor,
                Some(HOT_FIELD_OUTPUTS),
            )?;
            Some(spawn(&p, &field_path)?)
        } else {
            None
        };

        let shape = |name: &str, q: usize, g: &GraphContract| -> Vec<usize> {
            g.inputs
                .iter()
                .find(|s| s.name == name)
                .map(|s| s.concrete_shape(q))
                .unwrap_or_default()
        };
        let mut queries_full = zeros(&shape(QUERIES, q_plan + q_light, &contract.field));
        write_queries(&mut slice_mut(&mut queries_full)[3 * q_plan..], &light);
        let k = cfg.num_class;
        Ok(Self {
            images: zeros(&shape(IMAGES, 0, &contract.encoder)),
            velocity: zeros(&shape(VELOCITY, 0, &contract.encoder)),
            target: zeros(&shape(TARGET_POINT, 0, &contract.field)),
            queries_plan: zeros(&shape(QUERIES, q_plan, &contract.field)),
            queries_full,
            features: None,
            plan: fresh_plan.clone(),
            fresh_plan,

            raw: RawOutputs {
                plan_occupancy: vec![0.0; k * q_plan],
                plan_offsets: vec![0.0; 2 * q_plan],
                light_occupancy: vec![0.0; k * q_light],
                q_plan,
                q_light,
            },
            history_filled: false,
            last_target_m: [0.0; 2],
            last_speed_mps: 0.0,
            cfg,
            manifest,
            contract,
            dir: dir.to_path_buf(),
            options,
            encoder,
            field_full,
            field_plan,
            field_model,
            field_viz: None,
            executor,
            tuning,
        })
    }
}
