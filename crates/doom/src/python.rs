//! Finding the project's Python environment and the scenarios it ships.
//!
//! This module (with the CLI) is the only place that reads environment
//! variables: provisioning is the `doom` crate's business.

use std::path::{Path, PathBuf};

use crate::{Error, Result};

/// A Python interpreter that can import vizdoom, and the wheel's scenarios.
#[derive(Clone, Debug)]
pub struct PythonEnv {
    /// The interpreter (`<venv>/bin/python`).
    pub python: PathBuf,
    /// `vizdoom/scenarios` inside the venv's site-packages.
    pub scenarios: PathBuf,
}

impl PythonEnv {
    /// Locates the environment: `$SLAMDOOM_VENV`, then the venv the binary was
    /// built against, then a `.venv` in the current directory or any parent,
    /// then the repository's own `.venv`.
    pub fn locate() -> Result<Self> {
        let mut tried = Vec::new();
        let mut candidates: Vec<PathBuf> = Vec::new();
        if let Some(v) = std::env::var_os("SLAMDOOM_VENV") {
            candidates.push(v.into());
        }
        if let Some(v) = option_env!("SLAMDOOM_VENV") {
            candidates.push(v.into());
        }
        if let Ok(mut dir) = std::env::current_dir() {
            loop {
                candidates.push(dir.join(".venv"));
                if !dir.pop() {
                    break;
                }
            }
        }
        candidates.push(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv"));
        for venv in candidates {
            match Self::from_venv(&venv) {
                Some(env) => return Ok(env),
                None => tried.push(venv.display().to_string()),
            }
        }
        Err(Error::NoPython(format!("looked in {}", tried.join(", "))))
    }

    /// Checks one venv directory: it must hold `bin/python` and vizdoom.
    pub fn from_venv(venv: &Path) -> Option<Self> {
        let venv = venv.canonicalize().ok()?;
        let python = venv.join("bin/python");
        if !python.exists() {
            return None;
        }
        let lib = venv.join("lib");
        let scenarios = std::fs::read_dir(&lib)
            .ok()?
            .filter_map(|e| e.ok())
            .map(|e| e.path().join("site-packages/vizdoom/scenarios"))
            .find(|p| p.is_dir())?;
        Some(Self { python, scenarios })
    }

    /// The scenario names the wheel ships (its `.cfg` files), sorted.
    pub fn scenario_names(&self) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(&self.scenarios)
            .map(|rd| {
                rd.filter_map(|e| e.ok())
                    .filter_map(|e| {
                        let p = e.path();
                        (p.extension()? == "cfg").then(|| p.file_stem()?.to_str().map(str::to_owned))?
                    })
                    .collect()
            })
            .unwrap_or_default();
        names.sort();
        names
    }

    /// Resolves a scenario name (`deathmatch`) or a path to a `.cfg` file.
    pub fn scenario_path(&self, name: &str) -> Result<PathBuf> {
        let as_path = Path::new(name);
        if name.ends_with(".cfg") && as_path.is_file() {
            return Ok(as_path.to_path_buf());
        }
        let p = self.scenarios.join(format!("{name}.cfg"));
        if p.is_file() {
            Ok(p)
        } else {
            Err(Error::UnknownScenario { name: name.to_owned(), available: self.scenario_names().join(", ") })
        }
    }
}
