//! The skill library a planner plans with: the trained models of the skills a skeleton uses.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use vigil_skills::Skill;
use vigil_skills::models::SkillModel;

use crate::Result;

/// Trained skill models loaded from one directory (`<dir>/<skill>/`, as `vigil skills train` writes).
#[derive(Debug, Clone)]
pub struct SkillLibrary {
    dir: PathBuf,
    models: BTreeMap<Skill, SkillModel>,
}

impl SkillLibrary {
    /// Loads `skills` from `dir` (each once, whatever the order or repeats).
    ///
    /// # Errors
    /// [`crate::PlanError::Skill`] naming the file of a missing, corrupted or foreign model.
    pub fn load(dir: &Path, skills: impl IntoIterator<Item = Skill>) -> Result<Self> {
        let mut models = BTreeMap::new();
        for skill in skills {
            if let std::collections::btree_map::Entry::Vacant(e) = models.entry(skill) {
                e.insert(SkillModel::load(dir, skill)?);
            }
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            models,
        })
    }

    /// Loads every skill whose model directory exists under `dir` (at least one).
    ///
    /// # Errors
    /// As [`Self::load`].
    pub fn load_all(dir: &Path) -> Result<Self> {
        let present: Vec<Skill> = Skill::ALL
            .into_iter()
            .filter(|s| SkillModel::skill_dir(dir, *s).join("model.json").exists())
            .collect();
        if present.is_empty() {
            // Let the first skill's load name the missing file.
            return Self::load(dir, [Skill::Pick]);
        }
        Self::load(dir, present)
    }

    /// A library from models already in memory (tests, callers that train in-process).
    pub fn from_models(dir: &Path, models: impl IntoIterator<Item = SkillModel>) -> Self {
        Self {
            dir: dir.to_path_buf(),
            models: models.into_iter().map(|m| (m.card.skill, m)).collect(),
        }
    }

    /// The directory the models came from.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The model of `skill`, if loaded.
    pub fn get(&self, skill: Skill) -> Option<&SkillModel> {
        self.models.get(&skill)
    }

    /// The loaded skills' names, comma-separated.
    pub fn skill_names(&self) -> String {
        let names: Vec<&str> = self.models.keys().map(|s| s.name()).collect();
        if names.is_empty() {
            "none".into()
        } else {
            names.join(", ")
        }
    }
}
