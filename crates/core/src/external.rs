//! Baselines measured in the same run: a Python script (gym-pusht, PyTorch, NumPy) run as a child process
//! that prints its result as a JSON line.
//!
//! Every `vigil bench` command that compares against a reference implementation goes through
//! [`python_json`], so that a missing script, a failing interpreter and unparsable output all give the
//! same clear [`Error::Baseline`] naming the command.

use std::path::Path;
use std::process::Command;

use crate::Error;

/// Runs `python script args..` (from the current directory) and returns the last line of its standard
/// output that parses as a JSON object.
///
/// # Errors
/// [`Error::Baseline`] when the script does not exist, the interpreter cannot start or exits with a
/// failure (the last line of its standard error is quoted), or no output line is a JSON object.
pub fn python_json(
    python: &Path,
    script: &Path,
    args: &[String],
) -> Result<serde_json::Value, Error> {
    let command = format!(
        "{} {} {}",
        python.display(),
        script.display(),
        args.join(" ")
    );
    let fail = |reason: String| Error::Baseline {
        command: command.trim_end().to_owned(),
        reason,
    };
    if !script.exists() {
        return Err(fail(format!(
            "{} not found (run vigil from the repository root)",
            script.display()
        )));
    }
    let out = Command::new(python)
        .arg(script)
        .args(args)
        .output()
        .map_err(|e| fail(format!("cannot start {}: {e}", python.display())))?;
    if !out.status.success() {
        let stderr = String::from_utf8_lossy(&out.stderr);
        let last = stderr
            .lines()
            .rev()
            .find(|l| !l.trim().is_empty())
            .unwrap_or("");
        return Err(fail(format!("exited with {}: {last}", out.status)));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    text.lines()
        .rev()
        .filter(|l| l.trim_start().starts_with('{'))
        .find_map(|l| serde_json::from_str(l).ok())
        .ok_or_else(|| {
            fail(format!(
                "no JSON object in its output ({} bytes)",
                text.len()
            ))
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sh() -> &'static Path {
        Path::new("/bin/sh")
    }

    #[test]
    fn the_last_json_line_is_the_result() {
        let dir = tempfile::tempdir().unwrap();
        let script = dir.path().join("s.sh");
        std::fs::write(
            &script,
            "echo warming up\necho '{\"a\": 1}'\necho '{\"a\": 2}'\necho done\n",
        )
        .unwrap();
        let v = python_json(sh(), &script, &[]).unwrap();
        assert_eq!(v["a"], 2);
    }

    #[test]
    fn failures_name_the_command_and_the_reason() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("missing.py");
        let err = python_json(sh(), &missing, &["--x".into()])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("missing.py") && err.contains("not found"),
            "{err}"
        );

        let script = dir.path().join("fail.sh");
        std::fs::write(&script, "echo oops >&2\nexit 3\n").unwrap();
        let err = python_json(sh(), &script, &[]).unwrap_err().to_string();
        assert!(err.contains("fail.sh") && err.contains("oops"), "{err}");

        let script = dir.path().join("quiet.sh");
        std::fs::write(&script, "echo not json\n").unwrap();
        let err = python_json(sh(), &script, &[]).unwrap_err().to_string();
        assert!(err.contains("no JSON object"), "{err}");
    }
}
