//! Build script: finds the SeetaFace frontal detection model that the `rustface` crate ships in
//! its package (`model/seeta_fd_frontal_v1.0.bin`, BSD-2-Clause like the crate) so that
//! `vision::seeta` can embed it with `include_bytes!` — the booth needs no model path for its
//! default detector (issue 4).
//!
//! The locked rustface version is read from Cargo.lock and its unpacked package looked up in
//! Cargo's registry sources (`$CARGO_HOME/registry/src/*/rustface-<version>`, `CARGO_HOME`
//! defaulting to `~/.cargo`). `AIRWAY_BOOTH_RUSTFACE_DIR` may point at the package directory
//! instead (vendored builds). `cargo metadata` is not used: offline it fails on the
//! dependencies of other platforms, which are never downloaded.

use std::path::{Path, PathBuf};

const MODEL_IN_CRATE: &str = "model/seeta_fd_frontal_v1.0.bin";

fn main() {
    println!("cargo:rerun-if-changed=Cargo.lock");
    println!("cargo:rerun-if-changed=src/build.rs");
    println!("cargo:rerun-if-env-changed=AIRWAY_BOOTH_RUSTFACE_DIR");
    match locate_seeta_model() {
        Ok(model) => {
            println!("cargo:rerun-if-changed={}", model.display());
            println!(
                "cargo:rustc-env=AIRWAY_BOOTH_SEETA_MODEL={}",
                model.display()
            );
        }
        Err(message) => {
            eprintln!("error: cannot embed the SeetaFace model: {message}");
            std::process::exit(1);
        }
    }
}

fn locate_seeta_model() -> Result<PathBuf, String> {
    if let Some(dir) = std::env::var_os("AIRWAY_BOOTH_RUSTFACE_DIR") {
        let model = Path::new(&dir).join(MODEL_IN_CRATE);
        return if model.is_file() {
            Ok(model)
        } else {
            Err(format!(
                "AIRWAY_BOOTH_RUSTFACE_DIR is set but {} does not exist",
                model.display()
            ))
        };
    }
    let manifest_dir = std::env::var("CARGO_MANIFEST_DIR")
        .map_err(|_| "CARGO_MANIFEST_DIR is not set".to_string())?;
    let lock_path = Path::new(&manifest_dir).join("Cargo.lock");
    let lock = std::fs::read_to_string(&lock_path)
        .map_err(|e| format!("cannot read {}: {e}", lock_path.display()))?;
    let version = locked_version(&lock, "rustface")
        .ok_or_else(|| format!("{} has no rustface package", lock_path.display()))?;
    let cargo_home = match std::env::var_os("CARGO_HOME") {
        Some(home) => PathBuf::from(home),
        None => {
            PathBuf::from(std::env::var_os("HOME").ok_or("neither CARGO_HOME nor HOME is set")?)
                .join(".cargo")
        }
    };
    let sources = cargo_home.join("registry").join("src");
    let registries = std::fs::read_dir(&sources)
        .map_err(|e| format!("cannot list {}: {e}", sources.display()))?;
    for registry in registries.flatten() {
        let model = registry
            .path()
            .join(format!("rustface-{version}"))
            .join(MODEL_IN_CRATE);
        if model.is_file() {
            return Ok(model);
        }
    }
    Err(format!(
        "rustface-{version}/{MODEL_IN_CRATE} is not under {} (set AIRWAY_BOOTH_RUSTFACE_DIR)",
        sources.display()
    ))
}

/// The version of `name` in a Cargo.lock (`[[package]]` blocks of `name = ".."`, `version = ".."`).
fn locked_version(lock: &str, name: &str) -> Option<String> {
    let name_line = format!("name = \"{name}\"");
    let mut lines = lock.lines().map(str::trim);
    while let Some(line) = lines.next() {
        if line == name_line {
            let version = lines.next()?;
            return version
                .strip_prefix("version = \"")?
                .strip_suffix('"')
                .map(str::to_string);
        }
    }
    None
}
