//! `trainer export --format torch`: a run's network for PyTorch users. The
//! folder it writes holds the weights as they are (`model.safetensors`, our
//! names), `architecture.json` (what the names do not say) and
//! `trainer_qnet.py`, which rebuilds the network as an `nn.Module` whose
//! `state_dict` keys are the safetensors names (tests/export.rs checks that
//! its greedy actions are trainer's). A Python module rather than TorchScript:
//! libtorch can load TorchScript but tch cannot write it, and a readable
//! module is what a PyTorch user would write by hand.
// The `///` lines of the flags are clap's `--help` text, written for a
// terminal (`runs/<env>__<algo>`, `NAME[:SCALE]`), so rustdoc's HTML and
// link checks do not apply to them.
#![allow(rustdoc::invalid_html_tags, rustdoc::broken_intra_doc_links)]

use std::path::{Path, PathBuf};

use serde_json::json;

use crate::config::Config;
use crate::envs;
use crate::error::{Error, Result};
use crate::model::Architecture;
use crate::run_dir::{Which, open_run};

#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// Run folder.
    #[arg(long, value_name = "DIR")]
    pub run: PathBuf,
    /// Which weights: the best greedy evaluation during training, or the last.
    #[arg(long, value_enum, default_value = "best")]
    pub checkpoint: Which,
    /// What to write.
    #[arg(long, value_enum, default_value = "torch")]
    pub format: Format,
    /// Output folder (default: RUN/export-torch).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// The Python side, written next to the weights.
pub const TRAINER_QNET_PY: &str = include_str!("../model/trainer_qnet.py");

/// Export formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// A PyTorch module (trainer_qnet.py) with the safetensors weights.
    Torch,
}

/// `trainer export`: prints the folder written.
pub fn run(args: ExportArgs) -> anyhow::Result<u8> {
    let out = export(&args.run, args.checkpoint, args.format, args.out.as_deref())?;
    println!("exported {} to {}", args.run.display(), out.display());
    println!(
        "in Python: import sys; sys.path.insert(0, '{0}'); import trainer_qnet; net = trainer_qnet.load('{0}')",
        out.display()
    );
    Ok(0)
}

/// Writes the export folder (default `RUN/export-torch`) and returns it.
pub fn export(run: &Path, which: Which, format: Format, out: Option<&Path>) -> Result<PathBuf> {
    let Format::Torch = format;
    let (cfg, weights) = open_run(run, which)?;
    if cfg.common.algo.is_tabular() {
        return Err(Error::Input(format!(
            "{}: a {} run keeps a table, not a network; export writes networks (dqn, ddqn, rainbow)",
            run.display(),
            cfg.common.algo
        )));
    }
    if cfg.dqn.layer_norm && cfg.rainbow.dueling {
        return Err(Error::Input(format!(
            "{}: a dueling net with layer_norm does not export yet (trainer_qnet.py normalises a single chain); allowed: layer_norm or dueling",
            run.display()
        )));
    }
    // Loading checks that the file is this config's network.
    crate::checkpoint::load_network(&cfg, &weights)?;
    let n_actions = envs::make(cfg.common.env, 0, cfg.pixel_settings())?.n_actions();
    let out = out.map_or_else(|| run.join("export-torch"), Path::to_path_buf);
    if let Ok(meta) = std::fs::metadata(&out)
        && !meta.is_dir()
    {
        return Err(Error::Input(format!(
            "--out {} exists and is not a folder; give a folder to write the export into",
            out.display()
        )));
    }
    let _lock = crate::lock::FolderLock::acquire(&out)?;
    let bytes = std::fs::read(&weights).map_err(|e| Error::io(&weights, e))?;
    crate::files::write_whole(&out.join("model.safetensors"), &bytes)?;
    let arch = serde_json::to_string_pretty(&architecture(&cfg, n_actions))
        .map_err(|e| Error::Input(e.to_string()))?;
    crate::files::write_whole(&out.join("architecture.json"), (arch + "\n").as_bytes())?;
    crate::files::write_whole(&out.join("trainer_qnet.py"), TRAINER_QNET_PY.as_bytes())?;
    Ok(out)
}

/// What `trainer_qnet.py` needs beyond the weights' names and shapes.
fn architecture(cfg: &Config, n_actions: usize) -> serde_json::Value {
    let r = &cfg.rainbow;
    let input = match Architecture::from_config(cfg, 0) {
        Architecture::Conv {
            network,
            stack,
            height,
            width,
        } => {
            let (shapes, _) = network.conv_shapes();
            json!({
                "kind": "frames",
                "stack": stack,
                "height": height,
                "width": width,
                "scale": network.input_scale(),
                "conv_strides": shapes.iter().map(|s| s.2).collect::<Vec<_>>(),
            })
        }
        Architecture::Mlp { .. } => json!({ "kind": "vector" }),
    };
    json!({
        "format": "trainer-qnet-1",
        "env": cfg.common.env.name(),
        "algo": cfg.common.algo.to_string(),
        "n_actions": n_actions,
        "atoms": if r.distributional { r.n_atoms } else { 1 },
        "support": [r.v_min, r.v_max],
        "noisy": r.noisy,
        "input": input,
    })
}
