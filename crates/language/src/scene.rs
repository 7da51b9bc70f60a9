//! Scenes in the prompts' words: object names as the thesis writes them (`red box`), the symbolic
//! description (`on` / `inhand` / `under` over all object pairs), and calls and propositions read back
//! from an answer into the scene's names (`red_box`).

use vigil_envs::table::{Primitive, TableState};

/// `red_box` -> `red box`, `on(red_box, rack)` -> `on(red box, rack)`: the prompts' spelling of a name,
/// a call or a proposition.
pub fn prompt_name(scene_name: &str) -> String {
    scene_name.replace('_', " ")
}

/// The scene object an answer's name means: case, surrounding quotes and spaces vs underscores do
/// not matter (`Red Box`, `red_box`, `'red box'`); `None` when no object of `objects` matches.
pub fn scene_name(text: &str, objects: &[String]) -> Option<String> {
    let key: String = text
        .trim()
        .trim_matches(|c| c == '\'' || c == '"')
        .trim()
        .to_lowercase()
        .split(|c: char| c.is_whitespace() || c == '_')
        .filter(|w| !w.is_empty())
        .collect::<Vec<_>>()
        .join("_");
    objects.iter().find(|o| o.to_lowercase() == key).cloned()
}

/// The scene's objects (the table first, as the in-context examples list it).
pub fn objects(state: &TableState) -> Vec<String> {
    state.objects.iter().map(|o| o.name.clone()).collect()
}

/// A Python list literal of strings, as the prompts write them: `['a', 'b']`.
pub fn py_list<S: AsRef<str>>(items: &[S]) -> String {
    let inner: Vec<String> = items
        .iter()
        .map(|s| format!("'{}'", s.as_ref().replace('\'', "\\'")))
        .collect();
    format!("[{}]", inner.join(", "))
}

/// Splits `name(a, b)` into the name and its arguments; `None` when the text is not of that shape.
pub fn split_call(text: &str) -> Option<(String, Vec<String>)> {
    let t = text.trim();
    let open = t.find('(')?;
    let close = t.rfind(')')?;
    if close < open || !t[close + 1..].trim().is_empty() {
        return None;
    }
    let name = t[..open].trim().to_lowercase();
    if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
        return None;
    }
    let args = t[open + 1..close]
        .split(',')
        .map(|a| a.trim().to_string())
        .filter(|a| !a.is_empty())
        .collect();
    Some((name, args))
}

/// Why an answer's call was not kept.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Rejected {
    /// The text as answered.
    pub text: String,
    /// Why.
    pub reason: String,
}

/// What an answer's item may be: a primitive call or a goal proposition.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Grammar {
    /// What an item is, for the messages (`a call like pick(red box)`).
    pub shape: &'static str,
    /// The names it may use, with their arity.
    pub names: &'static [(&'static str, usize)],
    /// What the names are, for the messages (`a primitive (pick, place, pull, push)`).
    pub kind: &'static str,
}

/// The primitives an answer may call.
pub(crate) const CALLS: Grammar = Grammar {
    shape: "a call like pick(red box)",
    names: &[("pick", 1), ("place", 2), ("pull", 2), ("push", 3)],
    kind: "a primitive (pick, place, pull, push)",
};

/// Reads one item of an answer (`name(a, b)`) by `grammar`: a known name, its arity, every argument
/// an object of the scene. Returns the name and the arguments in scene names.
pub(crate) fn read_grounded(
    text: &str,
    objects: &[String],
    grammar: Grammar,
) -> Result<(String, Vec<String>), Rejected> {
    let reject = |reason: String| Rejected {
        text: text.to_string(),
        reason,
    };
    let (name, args) = split_call(text).ok_or_else(|| reject(format!("not {}", grammar.shape)))?;
    let Some(&(_, arity)) = grammar.names.iter().find(|(n, _)| *n == name) else {
        return Err(reject(format!("`{name}` is not {}", grammar.kind)));
    };
    if args.len() != arity {
        return Err(reject(format!(
            "`{name}` takes {arity} argument(s), got {}",
            args.len()
        )));
    }
    let names = args
        .iter()
        .map(|a| {
            scene_name(a, objects).ok_or_else(|| {
                reject(format!(
                    "`{a}` is not an object of the scene ({})",
                    objects.join(", ")
                ))
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok((name, names))
}

/// Reads one proposed call (`pull(red box, hook)`) into a [`Primitive`] over the scene's names. Only
/// the syntax and the names are checked here: whether the call makes sense in the state is for the
/// skills' Q-functions and the OOD filter to judge, as in the thesis.
///
/// # Errors
/// The [`Rejected`] reason: not a call, an unknown primitive, a wrong number of arguments, an object
/// not in the scene.
pub fn read_call(text: &str, objects: &[String]) -> Result<Primitive, Rejected> {
    let (name, args) = read_grounded(text, objects, CALLS)?;
    Primitive::parse(&format!("{name}({})", args.join(", "))).map_err(|e| Rejected {
        text: text.to_string(),
        reason: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn objs() -> Vec<String> {
        ["table", "rack", "hook", "red_box", "cyan_box"]
            .map(String::from)
            .to_vec()
    }

    #[test]
    fn names_round_trip_between_scene_and_prompt() {
        assert_eq!(prompt_name("red_box"), "red box");
        let o = objs();
        for t in ["red box", "Red Box", "red_box", " 'red box' ", "red  box"] {
            assert_eq!(scene_name(t, &o).as_deref(), Some("red_box"), "{t}");
        }
        assert_eq!(scene_name("green box", &o), None);
        assert_eq!(py_list(&["on(a, b)", "it's"]), r"['on(a, b)', 'it\'s']");
    }

    #[test]
    fn calls_are_read_into_scene_names_or_rejected_with_a_reason() {
        let o = objs();
        assert_eq!(
            read_call("pull(red box, hook)", &o).unwrap().to_string(),
            "pull(red_box, hook)"
        );
        assert_eq!(
            read_call(" Push(cyan box, hook, rack) ", &o)
                .unwrap()
                .to_string(),
            "push(cyan_box, hook, rack)"
        );
        for (text, why) in [
            ("pick(green box)", "not an object"),
            ("grasp(hook)", "not a primitive"),
            ("place(hook)", "takes 2"),
            ("pick hook", "not a call"),
            ("", "not a call"),
            ("pick(hook) now", "not a call"),
        ] {
            let e = read_call(text, &o).unwrap_err();
            assert!(e.reason.contains(why), "{text}: {}", e.reason);
        }
    }
}
