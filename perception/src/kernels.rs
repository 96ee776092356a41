//! Which matrix-product kernels tract runs for this machine: the instruction
//! set it detected, its dispatch ladder, and per optimised plan the kernel
//! each product lowered to. A bench or a tuning file that names the machine
//! also names what tract made of it, so two machines' frame times can be read
//! side by side.

use serde::Serialize;
use tract_linalg::isa;
use tract_linalg::mmm::MmmDispatch;
use tract_onnx::prelude::*;
use tract_onnx::tract_core::ops::matmul::optimized::OptMatMul;

/// The tract release this crate is built against (checked against
/// `Cargo.lock` by a unit test).
pub const TRACT_VERSION: &str = "0.23.10";

/// What tract's kernel selection sees on this machine.
#[derive(Debug, Clone, Serialize)]
pub struct TractMachine {
    /// The tract release.
    pub tract_version: &'static str,
    /// The instruction-set extensions tract detected (comma-separated, its names).
    pub isa: String,
    /// Its matrix-product dispatch tiers for this machine, highest precedence first.
    pub mmm_tiers: Vec<&'static str>,
}

impl TractMachine {
    /// Reads tract's view of the host.
    pub fn detect() -> Self {
        let dispatch = MmmDispatch::native();
        Self {
            tract_version: TRACT_VERSION,
            isa: format!("{:?}", isa::native()),
            mmm_tiers: dispatch.tiers().iter().map(|t| t.name).collect(),
        }
    }
}

/// One kernel of one plan: how many of the plan's matrix products run on it
/// and their multiply-accumulates per run.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct KernelUse {
    /// The graph (ONNX file) the plan was built from.
    pub graph: String,
    /// tract's kernel name (several, `/`-separated, where tract keeps one per mode).
    pub kernel: String,
    /// Matrix products of the plan on this kernel.
    pub products: usize,
    /// Multiply-accumulates of those products per run (0 where a dimension is symbolic).
    pub macs: u64,
}

/// The kernels of an optimised model, in order of first use.
pub(crate) fn kernel_uses(graph: &str, model: &TypedModel) -> Vec<KernelUse> {
    let mut uses: Vec<KernelUse> = Vec::new();
    for node in model.nodes() {
        let Some(op) = node.op_as::<OptMatMul>() else {
            continue;
        };
        let kernel = op
            .mmm
            .iter()
            .map(|m| m.name().to_string())
            .collect::<Vec<_>>()
            .join("/");
        let out: Option<i64> = op
            .c_fact
            .shape
            .iter()
            .try_fold(1i64, |acc, d| d.to_i64().ok().map(|v| acc * v));
        let k = op.guess_k().and_then(|k| k.to_i64().ok());
        let macs = match (out, k) {
            (Some(o), Some(k)) => u64::try_from(o * k).unwrap_or(0),
            _ => 0,
        };
        match uses.iter_mut().find(|u| u.kernel == kernel) {
            Some(u) => {
                u.products += 1;
                u.macs += macs;
            }
            None => uses.push(KernelUse {
                graph: graph.to_string(),
                kernel,
                products: 1,
                macs,
            }),
        }
    }
    uses
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tract_version_is_the_locked_one() {
        let lock = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../Cargo.lock"))
            .expect("Cargo.lock");
        let locked = lock
            .split("[[package]]")
            .find(|p| p.contains("name = \"tract-linalg\""))
            .and_then(|p| p.lines().find(|l| l.starts_with("version = ")))
            .map(|l| {
                l.trim_start_matches("version = ")
                    .trim_matches('"')
                    .to_string()
            })
            .expect("tract-linalg in Cargo.lock");
        assert_eq!(TRACT_VERSION, locked);
    }

    #[test]
    fn the_host_has_an_isa_and_a_dispatch_ladder() {
        let m = TractMachine::detect();
        assert!(!m.isa.is_empty());
        assert!(!m.mmm_tiers.is_empty(), "no dispatch tier for this host");
    }
}
