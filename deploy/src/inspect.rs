//! `tenon inspect CKPT` (and `tenon-edge inspect`): what a trained skill's file says of
//! itself, and a fingerprint of its tensors, so two files can be told to hold the same network
//! whatever their metadata.

use std::path::Path;

use protocol::Skill;
use protocol::wire::{NetworkShape, fnv1a64};
use serde::Serialize;
use skills::network::QNetwork;
use skills::{SkillMetadata, SkillSettings};

use crate::{DeployError, load_any_skill};

/// A skill file inspected.
#[derive(Clone, Debug, Serialize)]
pub struct Inspection {
    pub path: String,
    /// Told by the network's shape (the search's head has four actions, the insertion's five).
    pub skill: Skill,
    pub network: NetworkShape,
    /// FNV-1a 64 of every tensor's name, shape and f32 little-endian values, in the
    /// checkpoint's order: equal for the same network whatever the file's metadata.
    pub tensors_fnv1a64: String,
    /// What the file says of itself; `None` for a file written before schema 1.
    pub metadata: Option<SkillMetadata>,
    /// The settings the skill runs with where no flag is given: its file's, or b9a7abd's.
    pub runs_with: SkillSettings,
}

/// The fingerprint of a network's tensors ([`Inspection::tensors_fnv1a64`]).
pub fn tensors_fingerprint(net: &QNetwork) -> String {
    let mut bytes = Vec::new();
    for (name, dims, values) in net.named_tensors() {
        bytes.extend(name.as_bytes());
        for d in dims {
            bytes.extend((d as u64).to_le_bytes());
        }
        for v in values {
            bytes.extend(v.to_le_bytes());
        }
    }
    format!("{:016x}", fnv1a64(&bytes))
}

/// Reads and checks a skill file of either skill.
pub fn inspect(path: &Path) -> Result<Inspection, DeployError> {
    let (skill, file) = load_any_skill(path)?;
    let runs_with = file
        .metadata
        .as_ref()
        .map_or(SkillSettings::B9A7ABD, |m| m.settings);
    Ok(Inspection {
        path: path.display().to_string(),
        skill,
        network: file.net.shape(),
        tensors_fnv1a64: tensors_fingerprint(&file.net),
        metadata: file.metadata,
        runs_with,
    })
}

impl Inspection {
    /// For a person: a line per fact.
    pub fn text(&self) -> String {
        let n = &self.network;
        let s = &self.runs_with;
        let mut out = format!(
            "{}: the {} skill, LSTM {} and {}, {} actions (tensors {})\n",
            self.path, self.skill, n.h1, n.h2, n.actions, self.tensors_fnv1a64
        );
        match &self.metadata {
            Some(m) => {
                out.push_str(&format!(
                    "trained: stage {}, commit {}, metadata schema {}\n",
                    m.stage.as_deref().unwrap_or("not recorded"),
                    m.commit.as_deref().unwrap_or("not recorded"),
                    m.schema
                ));
                if let Some(cell) = &m.cell {
                    let get = |k: &str| cell.get(k).map_or("?".to_string(), |v| v.to_string());
                    out.push_str(&format!(
                        "cell: friction {} (spread {}), Gauss–Seidel sweeps {}, sensor {} mm above the tip\n",
                        get("friction"),
                        get("friction_spread"),
                        get("pgs_iterations"),
                        get("sensor_height_mm")
                    ));
                }
                out.push_str("settings (the file's):\n");
            }
            None => out.push_str(
                "no metadata (written before skill files said how they were trained): it runs with b9a7abd's settings unless flags say otherwise:\n",
            ),
        }
        for (flag, value) in s.named() {
            out.push_str(&format!("  {flag} {value}\n"));
        }
        out
    }
}
