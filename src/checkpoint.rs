//! Saving and loading network weights as safetensors, written atomically:
//! the weights go to a temporary file in the same folder, then a rename puts
//! them in place, so a run killed mid-write never leaves a torn checkpoint.

use std::collections::HashMap;
use std::path::Path;

use tch::Tensor;
use tch::nn::VarStore;

use crate::error::{Error, Result};

/// Writes `vs` to `path` (which should end in `.safetensors`) atomically.
pub fn save(vs: &VarStore, path: &Path) -> Result<()> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("weights");
    // The temporary name must end in .safetensors for tch to pick the format.
    if vs.device() != tch::Device::Cpu {
        let named: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
        return save_named(&named, path);
    }
    let tmp = path.with_file_name(format!(".{name}.tmp.safetensors"));
    vs.save(&tmp)?;
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

/// Writes named tensors to `path` (a `.safetensors`) atomically.
pub fn save_named(named: &[(String, Tensor)], path: &Path) -> Result<()> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("state");
    let tmp = path.with_file_name(format!(".{name}.tmp.safetensors"));
    // Files hold CPU tensors, whatever device trained them.
    let on_cpu: Vec<(String, Tensor)> = named
        .iter()
        .map(|(n, t)| (n.clone(), t.to_device(tch::Device::Cpu)))
        .collect();
    Tensor::write_safetensors(&on_cpu, &tmp)?;
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

/// Reads every tensor of a `.safetensors` file, by name.
pub fn load_named(path: &Path) -> Result<HashMap<String, Tensor>> {
    if !path.is_file() {
        return Err(Error::Input(format!(
            "checkpoint {} does not exist",
            path.display()
        )));
    }
    let named = Tensor::read_safetensors(path).map_err(|e| {
        let msg = e.to_string();
        Error::Input(format!(
            "checkpoint {}: {}",
            path.display(),
            msg.lines().next().unwrap_or("unreadable")
        ))
    })?;
    Ok(named.into_iter().collect())
}

/// Loads weights saved by [`save`] into `vs`, whose variables must match by
/// name and shape.
pub fn load(vs: &mut VarStore, path: &Path) -> Result<()> {
    if !path.is_file() {
        return Err(Error::Input(format!(
            "checkpoint {} does not exist",
            path.display()
        )));
    }
    vs.load(path).map_err(|e| {
        let msg = e.to_string();
        let first = msg.lines().next().unwrap_or("unreadable");
        Error::Input(format!("checkpoint {}: {first}", path.display()))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{InitRng, QNetwork};

    #[test]
    fn save_then_load_restores_the_weights_and_leaves_no_temp_file() {
        let dir = std::env::temp_dir().join(format!("trainer-ckpt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).ok();
        let path = dir.join("latest.safetensors");
        let a = QNetwork::mlp(4, &[8], 2, &mut InitRng::new(1)).expect("net");
        save(&a.vs, &path).expect("save");
        let mut b = QNetwork::mlp(4, &[8], 2, &mut InitRng::new(2)).expect("net");
        load(&mut b.vs, &path).expect("load");
        let x = tch::Tensor::ones([1, 4], (tch::Kind::Float, tch::Device::Cpu));
        assert!(a.forward(&x).equal(&b.forward(&x)));
        let names: Vec<_> = std::fs::read_dir(&dir)
            .map(|d| d.filter_map(|e| e.ok()).map(|e| e.file_name()).collect())
            .unwrap_or_default();
        assert_eq!(names, vec![std::ffi::OsString::from("latest.safetensors")]);

        let mut wrong = QNetwork::mlp(4, &[9], 2, &mut InitRng::new(3)).expect("net");
        let err = load(&mut wrong.vs, &path)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(err.starts_with("checkpoint ") && !err.contains('\n'), "{err}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
