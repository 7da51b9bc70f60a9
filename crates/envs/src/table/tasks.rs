//! The evaluation tasks as data files (`crates/envs/tasks/{stap,text2motion}/*.toml`, embedded in the
//! library): the 9 STAP tasks (initial specification and skeleton) and the 7 Text2Motion tasks
//! (instruction, initial specification, goal propositions, properties LH / LG / PAP).
//!
//! A task file:
//! ```toml
//! name = "hook_reach_0"
//! suite = "stap"                      # or "text2motion"
//! description = "..."
//! objects = ["rack", "hook", "blue_box"]
//! initial = ["on(hook, table)", "beyondworkspace(blue_box)"]
//! skeleton = ["pick(hook)", "pull(blue_box, hook)"]     # STAP: required
//! instruction = "How would you ...?"                    # Text2Motion: required
//! goal = [["on(red_box, rack)"], ["on(blue_box, rack)"]] # Text2Motion: any one conjunction
//! properties = ["LG", "PAP"]
//! ```

use serde::{Deserialize, Serialize};

use super::predicates::parse_proposition;
use super::primitive::Primitive;
use super::sampler::known_objects;
use crate::{EnvError, Result};

/// Which evaluation suite a task belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Suite {
    /// STAP (thesis ch. 4): tasks with a given skeleton.
    Stap,
    /// Text2Motion (thesis ch. 5): tasks given as an instruction and goal propositions.
    Text2motion,
}

/// One task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Task {
    /// Unique name.
    pub name: String,
    /// Suite.
    pub suite: Suite,
    /// One line on what the task is.
    #[serde(default)]
    pub description: String,
    /// Objects of the scene (the table is implied).
    #[serde(default)]
    pub objects: Vec<String>,
    /// The initial symbolic specification (propositions; `not p(...)` negates).
    pub initial: Vec<String>,
    /// STAP: the plan skeleton.
    #[serde(default)]
    pub skeleton: Vec<String>,
    /// Text2Motion: the instruction.
    #[serde(default)]
    pub instruction: Option<String>,
    /// Text2Motion: goal as a disjunction of conjunctions of `on` / `inhand` / `under` propositions.
    #[serde(default)]
    pub goal: Vec<Vec<String>>,
    /// Text2Motion: LH (long horizon), LG (lifted goals), PAP (partial affordance perception).
    #[serde(default)]
    pub properties: Vec<String>,
}

/// The embedded task files, `(file name, text)`.
const FILES: [(&str, &str); 16] = [
    (
        "stap/hook_reach_0.toml",
        include_str!("../../tasks/stap/hook_reach_0.toml"),
    ),
    (
        "stap/hook_reach_1.toml",
        include_str!("../../tasks/stap/hook_reach_1.toml"),
    ),
    (
        "stap/hook_reach_2.toml",
        include_str!("../../tasks/stap/hook_reach_2.toml"),
    ),
    (
        "stap/constrained_packing_0.toml",
        include_str!("../../tasks/stap/constrained_packing_0.toml"),
    ),
    (
        "stap/constrained_packing_1.toml",
        include_str!("../../tasks/stap/constrained_packing_1.toml"),
    ),
    (
        "stap/constrained_packing_2.toml",
        include_str!("../../tasks/stap/constrained_packing_2.toml"),
    ),
    (
        "stap/rearrangement_push_0.toml",
        include_str!("../../tasks/stap/rearrangement_push_0.toml"),
    ),
    (
        "stap/rearrangement_push_1.toml",
        include_str!("../../tasks/stap/rearrangement_push_1.toml"),
    ),
    (
        "stap/rearrangement_push_2.toml",
        include_str!("../../tasks/stap/rearrangement_push_2.toml"),
    ),
    (
        "text2motion/lh_0.toml",
        include_str!("../../tasks/text2motion/lh_0.toml"),
    ),
    (
        "text2motion/lh_1.toml",
        include_str!("../../tasks/text2motion/lh_1.toml"),
    ),
    (
        "text2motion/lh_lg_0.toml",
        include_str!("../../tasks/text2motion/lh_lg_0.toml"),
    ),
    (
        "text2motion/lh_lg_po_0.toml",
        include_str!("../../tasks/text2motion/lh_lg_po_0.toml"),
    ),
    (
        "text2motion/lh_lg_po_1.toml",
        include_str!("../../tasks/text2motion/lh_lg_po_1.toml"),
    ),
    (
        "text2motion/lh_lg_po_2.toml",
        include_str!("../../tasks/text2motion/lh_lg_po_2.toml"),
    ),
    (
        "text2motion/lg_po_0.toml",
        include_str!("../../tasks/text2motion/lg_po_0.toml"),
    ),
];

/// All 16 built-in tasks, parsed and validated, in file order.
///
/// # Errors
/// [`EnvError::InvalidTask`] naming the file, field and value (a bug in the embedded files; a test checks
/// them).
pub fn builtin_tasks() -> Result<Vec<Task>> {
    FILES.iter().map(|(f, text)| Task::parse(text, f)).collect()
}

/// The built-in task with this name.
///
/// # Errors
/// [`EnvError::InvalidSpec`] naming the known tasks when there is none.
pub fn builtin_task(name: &str) -> Result<Task> {
    let tasks = builtin_tasks()?;
    let known: Vec<String> = tasks.iter().map(|t| t.name.clone()).collect();
    tasks
        .into_iter()
        .find(|t| t.name == name)
        .ok_or_else(|| EnvError::InvalidSpec {
            what: name.to_owned(),
            reason: format!("unknown task (known: {})", known.join(", ")),
        })
}

impl Task {
    /// Parses and validates a task file's text; `file` names it in errors.
    ///
    /// # Errors
    /// [`EnvError::InvalidTask`] naming the file, field and value.
    pub fn parse(text: &str, file: &str) -> Result<Self> {
        let task: Self = toml::from_str(text).map_err(|e| EnvError::InvalidTask {
            file: file.to_owned(),
            field: e.span().map_or_else(
                || "?".to_owned(),
                |s| format!("bytes {}..{}", s.start, s.end),
            ),
            value: String::new(),
            reason: e.message().to_owned(),
        })?;
        task.validate(file)?;
        Ok(task)
    }

    /// Reads, parses and validates a task file.
    ///
    /// # Errors
    /// [`EnvError::Io`] when unreadable; [`EnvError::InvalidTask`] otherwise.
    pub fn from_file(path: &std::path::Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| EnvError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Checks names, predicates, arities, primitives and what each suite requires.
    ///
    /// # Errors
    /// [`EnvError::InvalidTask`] naming the file, field and value.
    pub fn validate(&self, file: &str) -> Result<()> {
        let bad = |field: &str, value: &str, reason: String| {
            Err(EnvError::InvalidTask {
                file: file.to_owned(),
                field: field.to_owned(),
                value: format!("{value:?}"),
                reason,
            })
        };
        if self.name.trim().is_empty() {
            return bad("name", &self.name, "must not be empty".into());
        }
        let known = known_objects();
        for (i, o) in self.objects.iter().enumerate() {
            if !known.contains(&o.as_str()) {
                return bad(
                    &format!("objects[{i}]"),
                    o,
                    format!("unknown object (known: {})", known.join(", ")),
                );
            }
        }
        let in_scene = |n: &str| n == "table" || self.objects.iter().any(|o| o == n);
        let check_prop = |field: String, p: &str, goal: bool| -> Result<()> {
            let body = p.trim().strip_prefix("not ").unwrap_or(p.trim());
            let (name, args) = parse_proposition(body).map_err(|e| EnvError::InvalidTask {
                file: file.to_owned(),
                field: field.clone(),
                value: format!("{p:?}"),
                reason: e.to_string(),
            })?;
            let arity = match name.as_str() {
                "on" | "under" | "infront" | "nonblocking" => 2,
                "inhand" | "inworkspace" | "beyondworkspace" | "incollisionzone"
                | "inoperationalzone" | "inobstructionzone" | "free" | "aligned" | "upright" => 1,
                _ => 0,
            };
            let reason = if arity == 0 {
                Some(format!("unknown predicate `{name}`"))
            } else if goal && !matches!(name.as_str(), "on" | "inhand" | "under") {
                Some("goals use only on, inhand, under".to_owned())
            } else if args.len() != arity {
                Some(format!("`{name}` takes {arity} argument(s)"))
            } else {
                args.iter()
                    .find(|a| !in_scene(a))
                    .map(|a| format!("`{a}` is not in `objects`"))
            };
            match reason {
                Some(reason) => bad(&field, p, reason),
                None => Ok(()),
            }
        };
        for (i, p) in self.initial.iter().enumerate() {
            check_prop(format!("initial[{i}]"), p, false)?;
        }
        for (i, conj) in self.goal.iter().enumerate() {
            for (j, p) in conj.iter().enumerate() {
                check_prop(format!("goal[{i}][{j}]"), p, true)?;
            }
        }
        for (i, s) in self.skeleton.iter().enumerate() {
            let field = format!("skeleton[{i}]");
            let step = Primitive::parse(s).map_err(|e| EnvError::InvalidTask {
                file: file.to_owned(),
                field: field.clone(),
                value: format!("{s:?}"),
                reason: e.to_string(),
            })?;
            if let Some(a) = step.arguments().into_iter().find(|a| !in_scene(a)) {
                return bad(&field, s, format!("`{a}` is not in `objects`"));
            }
        }
        for (i, p) in self.properties.iter().enumerate() {
            if !matches!(p.as_str(), "LH" | "LG" | "PAP") {
                return bad(
                    &format!("properties[{i}]"),
                    p,
                    "must be LH, LG or PAP".into(),
                );
            }
        }
        match self.suite {
            Suite::Stap if self.skeleton.is_empty() => {
                bad("skeleton", "[]", "STAP tasks need a skeleton".into())
            }
            Suite::Text2motion if self.instruction.is_none() => bad(
                "instruction",
                "",
                "Text2Motion tasks need an instruction".into(),
            ),
            Suite::Text2motion if self.goal.is_empty() => {
                bad("goal", "[]", "Text2Motion tasks need a goal".into())
            }
            _ => Ok(()),
        }
    }

    /// Whether a state satisfies the goal (any conjunction); `false` when there is no goal.
    ///
    /// # Errors
    /// [`EnvError::InvalidSpec`] for propositions naming objects absent from the state.
    pub fn goal_reached(&self, state: &super::TableState) -> Result<bool> {
        for conj in &self.goal {
            let mut all = true;
            for p in conj {
                if !super::predicates::holds(state, p)? {
                    all = false;
                    break;
                }
            }
            if all {
                return Ok(true);
            }
        }
        Ok(false)
    }
}
