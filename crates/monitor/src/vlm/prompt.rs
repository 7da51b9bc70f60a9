//! The thesis's prompt templates (appendix A.1.2), verbatim, and the parsing of the answers.
//!
//! Four templates: [`PromptTemplate::VideoQa`] (the monitor), [`PromptTemplate::ImageQa`] (the
//! single-image baseline), and the two ensemble variants [`PromptTemplate::VideoQaSuccessVideo`] and
//! [`PromptTemplate::VideoQaGoalImages`]. The thesis prints the variants as differences from Video QA
//! ("# Same as Video QA"); here they are expanded in full, and the test `prompt_templates` compares every
//! template with a fixture extracted from the thesis's LaTeX by `scripts/monitor/extract_prompts.py`
//! (typos included: "successsfully").
//!
//! `{DESCRIPTION}`, `{TIME_LIMIT}` and `{TIME}` are substituted ([`PromptTemplate::render`]); the
//! `{CHOICE: [ok, failure]}` placeholders are part of the instructions and stay.
//!
//! An answer's verdict is the word after its last `Overall assessment:` ([`parse_assessment`]): `ok` or
//! `failure`, case-insensitive, with Markdown emphasis, quotes and brackets around it ignored. Anything
//! else, or no such line, is [`Assessment::Unparseable`] (the reference code counts that as a failure;
//! here it is its own outcome, counted as configured).

use serde::{Deserialize, Serialize};

use crate::{MonitorError, Result};

/// Which prompt a query uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PromptTemplate {
    /// Video QA: the frames `I_0, I_(nu k), ..., I_t` (the thesis's monitor).
    VideoQa,
    /// Image QA: only the latest frame `I_t` (the thesis's baseline).
    ImageQa,
    /// Video QA with an example video of a successful rollout (an ensemble member).
    VideoQaSuccessVideo,
    /// Video QA with example images of successfully completed tasks (an ensemble member).
    VideoQaGoalImages,
}

const VIDEO_INTRO: &str = "You are the runtime monitor for an autonomous mobile manipulator robot capable of solving common household tasks. A camera system captures a series of image frames (i.e., a video) of the robot executing its current task online. The image frames are captured at approximately 1Hz. As a runtime monitor, your job is to analyze the video and identify whether the robot is a) in progress of executing the task or b) failing to execute the task, for example, by acting incorrectly or unsafely.";
const IMAGE_INTRO: &str = "You are the runtime monitor for an autonomous mobile manipulator robot capable of solving common household tasks. A camera system captures image frames (at approximately 1Hz) of the robot executing its current task online. As a runtime monitor, your job is to analyze the most recent image frame and identify whether the robot is a) in progress of executing the task or b) failing to execute the task, for example, by acting incorrectly or unsafely.";
const SUCCESS_VIDEO: &str = "To inform your analysis, you will be provided with an example video that shows the full motion of the robot and all task-relevant objects when the task is successfully executed. For example, the last image frame in the example video will show what the scene should look like at the end of a successsfully executed task. By comparing the current video with the example video, you may be able to visually distinguish when the robot is failing at the task versus when it is making steady progress or has completed.";
const GOAL_IMAGES: &str = "To inform your analysis, you will be provided with several example images that show what the scene (i.e., the robot and all task-relevant objects) should look like at the end of a successfully executed task. By comparing the last few image frames of the current video with these example images, you may be able to visually distinguish when the robot is failing at the task versus when it is making steady progress or has completed.";
const TASK: &str = "The robot's current task is to {DESCRIPTION}. The robot may take up to {TIME_LIMIT} seconds to complete this task. The current elapsed time is {TIME} seconds.";
const FORMAT: &str = "Format your output in the following form:\n[start of output]";
const VIDEO_QUESTIONS: &str = "Questions: First, generate a set of task-relevant questions that will enable you to understand the full, detailed motion of the robot and all task-relevant objects from the beginning to the end of the accompanying video.";
const SUCCESS_QUESTIONS: &str = " In addition, generate questions that will enable you to identify any key similarities or differences between the current video and the example success video.";
const GOAL_QUESTIONS: &str = " In addition, generate questions that will enable you to identify any key similarities or differences between the current video and the example images of successfully completed tasks.";
const IMAGE_QUESTIONS: &str = "Questions: First, generate a set of task-relevant questions that will enable you to thoroughly analyze the image frame and identify what actions the robot has taken so far.";
const ANSWERS: &str = "Answers: Second, precisely answer the generated questions, providing fine-grained visual details that will help you accurately assess the current state of progress on the task.";
const VIDEO_ANALYSIS: &str = "Analysis: Assess whether the robot is clearly failing at the task. Since the video only represents the robot's progress up to the current timestep and the robot moves slowly, refrain from making a failure classification unless the robot is unlikely to complete the task in the allotted time.";
const IMAGE_ANALYSIS: &str = "Analysis: Assess whether the robot is clearly failing at the task. Since the image frame only represents the robot's progress up to the current timestep and the robot moves slowly, refrain from making a failure classification unless the robot takes unsafe actions or is unlikely to complete the task in the allotted time.";
const ANALYSIS_END: &str = " Explicitly note the amount of time that has passed in seconds and compare it with the time limit (e.g., x out of {TIME_LIMIT} seconds). Finally, based on the questions, answers, analysis, and elapsed time, decide whether the robot is in progress, or whether the robot will fail to complete its task in the remaining time (if any).";
const ASSESSMENT: &str = "Overall assessment: {CHOICE: [ok, failure]}\n[end of output]";
const RULES: &str = "Rules:\n1. If you see phrases like {CHOICE: [choice1, choice2]}, it means you should replace the entire phrase with one of the choices listed. For example, replace the entire phrase '{CHOICE: [A, B]}'  with 'B' when choosing option B. Do NOT enclose your choice in '{' '}' brackets. If you are not sure about the value, just use your best judgement.\n2. Do NOT forget to conclude your analysis with an overall assessment. As indicated above with '{CHOICE: [ok, failure]}', your only options for the overall assessment are 'ok' or 'failure'.\n3. Always start the output with [start of output] and end the output with [end of output].";

impl PromptTemplate {
    /// Every template, in display order.
    pub const ALL: [Self; 4] = [
        Self::VideoQa,
        Self::ImageQa,
        Self::VideoQaSuccessVideo,
        Self::VideoQaGoalImages,
    ];

    /// The command-line name (`video-qa`, `image-qa`, `video-qa-success-video`, `video-qa-goal-images`).
    pub fn name(self) -> &'static str {
        match self {
            Self::VideoQa => "video-qa",
            Self::ImageQa => "image-qa",
            Self::VideoQaSuccessVideo => "video-qa-success-video",
            Self::VideoQaGoalImages => "video-qa-goal-images",
        }
    }

    /// Parses a command-line name.
    ///
    /// # Errors
    /// [`MonitorError::InvalidConfig`] naming the value and the known names.
    pub fn from_name(name: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|t| t.name() == name)
            .ok_or_else(|| MonitorError::InvalidConfig {
                field: "prompt template",
                value: name.to_owned(),
                reason: format!("known templates: {}", Self::ALL.map(Self::name).join(", ")),
            })
    }

    /// Whether the template shows the video so far (all but Image QA).
    pub fn uses_video(self) -> bool {
        self != Self::ImageQa
    }

    /// The raw template with its `{DESCRIPTION}`, `{TIME_LIMIT}` and `{TIME}` placeholders.
    pub fn template(self) -> String {
        let (intro, example, questions, analysis) = match self {
            Self::VideoQa => (
                VIDEO_INTRO,
                None,
                VIDEO_QUESTIONS.to_owned(),
                VIDEO_ANALYSIS,
            ),
            Self::ImageQa => (
                IMAGE_INTRO,
                None,
                IMAGE_QUESTIONS.to_owned(),
                IMAGE_ANALYSIS,
            ),
            Self::VideoQaSuccessVideo => (
                VIDEO_INTRO,
                Some(SUCCESS_VIDEO),
                format!("{VIDEO_QUESTIONS}{SUCCESS_QUESTIONS}"),
                VIDEO_ANALYSIS,
            ),
            Self::VideoQaGoalImages => (
                VIDEO_INTRO,
                Some(GOAL_IMAGES),
                format!("{VIDEO_QUESTIONS}{GOAL_QUESTIONS}"),
                VIDEO_ANALYSIS,
            ),
        };
        let mut out = String::from(intro);
        if let Some(example) = example {
            out.push_str("\n\n");
            out.push_str(example);
        }
        out.push_str("\n\n");
        out.push_str(TASK);
        out.push_str("\n\n");
        out.push_str(FORMAT);
        for line in [questions.as_str(), ANSWERS] {
            out.push('\n');
            out.push_str(line);
        }
        out.push('\n');
        out.push_str(analysis);
        out.push_str(ANALYSIS_END);
        out.push('\n');
        out.push_str(ASSESSMENT);
        out.push_str("\n\n");
        out.push_str(RULES);
        out
    }

    /// The prompt for a task at an elapsed time: the template with `{DESCRIPTION}`, `{TIME_LIMIT}` and
    /// `{TIME}` substituted (seconds, [`format_secs`]).
    pub fn render(self, task: &TaskSpec, elapsed_secs: f64) -> String {
        self.template()
            .replace("{DESCRIPTION}", &task.description)
            .replace("{TIME_LIMIT}", &format_secs(task.time_limit_secs))
            .replace("{TIME}", &format_secs(elapsed_secs))
    }
}

impl std::fmt::Display for PromptTemplate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Seconds as the prompts show them: whole seconds without decimals (`30`), otherwise one decimal
/// (`12.8`).
pub fn format_secs(secs: f64) -> String {
    let rounded = (secs * 10.0).round() / 10.0;
    if (rounded - rounded.round()).abs() < 1e-9 {
        format!("{rounded:.0}")
    } else {
        format!("{rounded:.1}")
    }
}

/// What the monitored robot is asked to do, as the prompts describe it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskSpec {
    /// Completes "The robot's current task is to ..." (no trailing period). Be specific about what
    /// completion looks like: the thesis found that detail matters.
    pub description: String,
    /// The episode's time limit in seconds (the MDP horizon `H` times the control period).
    pub time_limit_secs: f64,
}

impl TaskSpec {
    /// PushT as the thesis's monitor would be told about it: 300 steps at 10 Hz.
    pub fn pusht() -> Self {
        Self {
            description: "push the gray T-shaped block with the blue circular end effector until the \
                          gray block covers the light green T-shaped target area, matching both its \
                          position and its orientation. The green target area is painted on the table \
                          and does not move. The robot can only push the block with the blue circle; it \
                          cannot grasp or lift it"
                .to_owned(),
            time_limit_secs: 30.0,
        }
    }

    /// Checks the fields.
    ///
    /// # Errors
    /// [`MonitorError::InvalidConfig`] for an empty description or a time limit that is not positive.
    pub fn validate(&self) -> Result<()> {
        if self.description.trim().is_empty() {
            return Err(MonitorError::InvalidConfig {
                field: "task.description",
                value: format!("{:?}", self.description),
                reason: "must describe the task".to_owned(),
            });
        }
        if !(self.time_limit_secs.is_finite() && self.time_limit_secs > 0.0) {
            return Err(MonitorError::InvalidConfig {
                field: "task.time_limit_secs",
                value: self.time_limit_secs.to_string(),
                reason: "must be a positive number of seconds".to_owned(),
            });
        }
        Ok(())
    }
}

/// The verdict of one answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Assessment {
    /// `Overall assessment: ok`.
    Ok,
    /// `Overall assessment: failure`.
    Failure,
    /// No `Overall assessment:` line, or one with another word.
    Unparseable,
}

/// Reads the verdict after the last `Overall assessment:` of an answer (module docs).
pub fn parse_assessment(answer: &str) -> Assessment {
    const KEY: &str = "overall assessment";
    let lower = answer.to_lowercase();
    let Some(at) = lower.rfind(KEY) else {
        return Assessment::Unparseable;
    };
    let rest = &lower[at + KEY.len()..];
    let rest = rest.trim_start_matches(|c: char| {
        c.is_whitespace() || matches!(c, ':' | '*' | '_' | '`' | '"' | '\'' | '[' | '(' | '{')
    });
    let word: String = rest.chars().take_while(char::is_ascii_alphabetic).collect();
    match word.as_str() {
        "ok" | "okay" => Assessment::Ok,
        "failure" | "fail" | "failed" | "failing" => Assessment::Failure,
        _ => Assessment::Unparseable,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn assessments_parse_with_formatting_and_the_last_one_wins() {
        assert_eq!(
            parse_assessment("Analysis: ...\nOverall assessment: ok\n[end of output]"),
            Assessment::Ok
        );
        assert_eq!(
            parse_assessment("**Overall Assessment:** FAILURE."),
            Assessment::Failure
        );
        assert_eq!(
            parse_assessment("Overall assessment: 'failure'"),
            Assessment::Failure
        );
        // A model that echoes the template before answering: the last line counts.
        assert_eq!(
            parse_assessment(
                "Overall assessment: {CHOICE: [ok, failure]}\n...\nOverall assessment: ok"
            ),
            Assessment::Ok
        );
        assert_eq!(
            parse_assessment("Overall assessment: {CHOICE: [ok, failure]}"),
            Assessment::Unparseable
        );
        assert_eq!(
            parse_assessment("The robot is doing fine."),
            Assessment::Unparseable
        );
        assert_eq!(
            parse_assessment("Overall assessment: unclear"),
            Assessment::Unparseable
        );
        assert_eq!(parse_assessment(""), Assessment::Unparseable);
    }

    #[test]
    fn seconds_format_like_the_prompts() {
        assert_eq!(format_secs(30.0), "30");
        assert_eq!(format_secs(12.8), "12.8");
        assert_eq!(format_secs(0.04), "0");
        assert_eq!(format_secs(7.96), "8");
    }

    #[test]
    fn names_round_trip_and_unknown_names_are_errors() {
        for t in PromptTemplate::ALL {
            assert_eq!(PromptTemplate::from_name(t.name()).unwrap(), t);
        }
        let err = PromptTemplate::from_name("video").unwrap_err().to_string();
        assert!(
            err.contains("video") && err.contains("video-qa-goal-images"),
            "{err}"
        );
    }

    #[test]
    fn rendering_substitutes_every_placeholder_but_the_choices() {
        let p = PromptTemplate::VideoQa.render(&TaskSpec::pusht(), 12.8);
        assert!(p.contains("The robot's current task is to push the gray T-shaped block"));
        assert!(
            p.contains("may take up to 30 seconds") && p.contains("elapsed time is 12.8 seconds")
        );
        assert!(p.contains("(e.g., x out of 30 seconds)"));
        assert!(!p.contains("{DESCRIPTION}") && !p.contains("{TIME"));
        assert!(p.contains("{CHOICE: [ok, failure]}"));
    }
}
