//! `aorta exam start|abort|resume`: commands to the planner's `exam/command` queryable from a
//! terminal (the dashboard sends the same messages). `start --wait` follows the exam's
//! status and prints its report as JSON.

use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use aorta_proto::{Topic, v1};
use aorta_runtime::{Node, NodeArgs, Shutdown};

#[derive(clap::Subcommand)]
pub enum ExamCommand {
    /// Start an exam on the probe where it is now.
    Start {
        /// The patient's pseudonym: a site prefix of 1–12 capital letters, an optional '-', then
        /// 1–12 digits (e.g. IT-0001); never a name.
        #[arg(long)]
        patient: String,
        /// Sweep cranio-caudally after measuring.
        #[arg(long)]
        sweep: bool,
        /// Follow the exam and print its report (JSON) when it ends.
        #[arg(long)]
        wait: bool,
        /// Give up waiting after this long, s.
        #[arg(long, default_value_t = 600.0)]
        timeout_s: f64,
        #[command(flatten)]
        node: NodeArgs,
    },
    /// Abort the running exam (releases the force and retracts).
    Abort {
        /// Only if this exam is the running one (default: whichever runs).
        #[arg(long, default_value = "")]
        exam: String,
        /// Why (recorded).
        #[arg(long, default_value = "")]
        reason: String,
        #[command(flatten)]
        node: NodeArgs,
    },
    /// Resume a paused exam.
    Resume {
        /// Only if this exam is the running one (default: whichever runs).
        #[arg(long, default_value = "")]
        exam: String,
        #[command(flatten)]
        node: NodeArgs,
    },
}

fn request(command: v1::exam_command::Command) -> v1::ExamCommand {
    let user = std::env::var("USER").unwrap_or_else(|_| "cli".into());
    v1::ExamCommand {
        header: Some(v1::Header { stamp_ns: aorta_runtime::now_ns(), seq: 1, frame_id: String::new() }),
        requested_by: format!("cli:{user}"),
        command: Some(command),
    }
}

/// The line `--wait` prints for a status of exam `exam_id`; `None` for another exam's (an
/// earlier exam's last status, the idle planner's) or an empty message.
fn status_line(s: &v1::ExamStatus, exam_id: &str) -> Option<String> {
    if s.message.is_empty() || s.exam_id != exam_id {
        return None;
    }
    let state = v1::ExamState::try_from(s.state).map_or("?".into(), |x| format!("{x:?}"));
    Some(format!(
        "[{:6.1} s] {state:<10} level {} layer {} c = {:5.1}  {}",
        s.elapsed_s, s.level, s.layer, s.cost, s.message
    ))
}

pub fn run(cmd: ExamCommand) -> anyhow::Result<ExitCode> {
    let (node_args, command, wait) = match cmd {
        ExamCommand::Start { patient, sweep, wait, timeout_s, node } => {
            let options = sweep.then_some(v1::ExamOptions { sweep: true, sweep_length_mm: 0.0, sweep_step_mm: 0.0 });
            let start = v1::StartExam { patient_pseudonym: patient, options };
            (node, v1::exam_command::Command::Start(start), wait.then_some(timeout_s))
        }
        ExamCommand::Abort { exam, reason, node } => {
            (node, v1::exam_command::Command::Abort(v1::AbortExam { exam_id: exam, reason }), None)
        }
        ExamCommand::Resume { exam, node } => {
            (node, v1::exam_command::Command::Resume(v1::ResumeExam { exam_id: exam }), None)
        }
    };
    if let Some(t) = wait
        && !(t.is_finite() && t > 0.0)
    {
        anyhow::bail!("--timeout-s {t}: must be a positive number of seconds");
    }
    let Some(config) = crate::services::load_config(crate::services::tool_defaults(), &node_args)? else {
        return Ok(ExitCode::SUCCESS);
    };
    aorta_runtime::init_logging(crate::services::TOOL_LOG);
    let rt = crate::services::runtime()?;
    rt.block_on(async move {
        let node = Node::start("exam-cli", &config, Shutdown::new()).await?;
        let (tx, mut reports) = tokio::sync::mpsc::unbounded_channel();
        let _sub = node
            .subscribe(Topic::ExamReport, move |r: v1::ExamReport| {
                let _ = tx.send(r);
            })
            .await?;
        let (_status_sub, mut status) = node.subscribe_latest::<v1::ExamStatus>(Topic::ExamStatus).await?;
        let (_alive_watch, alive) = node.watch_alive().await?;
        let reply = node
            .query::<v1::ExamCommand, v1::ExamReply>(Topic::ExamCommand, &request(command), Duration::from_secs(5))
            .await
            .context("exam/command")?;
        if !reply.accepted {
            eprintln!("refused: {}", reply.message);
            node.close().await;
            return Ok(ExitCode::FAILURE);
        }
        eprintln!("{}: {}", reply.exam_id, reply.message);
        let Some(timeout_s) = wait else {
            node.close().await;
            return Ok(ExitCode::SUCCESS);
        };
        let deadline = tokio::time::Instant::now() + Duration::from_secs_f64(timeout_s);
        let (watching, mut planner_seen) = (tokio::time::Instant::now(), false);
        let mut check = tokio::time::interval(Duration::from_millis(200));
        loop {
            tokio::select! {
                _ = tokio::time::sleep_until(deadline) => anyhow::bail!("no report for {} within {timeout_s} s", reply.exam_id),
                Some(r) = reports.recv() => if r.exam_id == reply.exam_id {
                    println!("{}", serde_json::to_string_pretty(&aorta_proto::json::exam_report(&r))?);
                    node.close().await;
                    let measured = r.outcome == v1::ExamOutcome::Measured as i32;
                    if !measured {
                        let outcome = v1::ExamOutcome::try_from(r.outcome).map_or("?".into(), |x| format!("{x:?}"));
                        eprintln!("{}: {outcome}: {}", r.exam_id, r.reason);
                    }
                    return Ok(if measured { ExitCode::SUCCESS } else { ExitCode::FAILURE });
                },
                _ = check.tick() => {
                    // The planner's token goes when it dies: no report will come. (Tokens arrive
                    // one by one at first: missing counts once it was seen, or after 3 s.)
                    let has = alive.borrow().contains(aorta_planner::service::NAME);
                    planner_seen |= has;
                    if !has && (planner_seen || watching.elapsed() > Duration::from_secs(3)) {
                        node.close().await;
                        anyhow::bail!(
                            "the planner stopped during {} (its liveliness token is gone): no report will come; \
                             a restarted planner marks the exam interrupted",
                            reply.exam_id
                        );
                    }
                }
                Ok(()) = status.changed() => {
                    if let Some(line) = status.borrow_and_update().as_ref().and_then(|s| status_line(s, &reply.exam_id)) {
                        eprintln!("{line}");
                    }
                }
            }
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_started_exams_status_is_printed() {
        let status = |id: &str, message: &str| v1::ExamStatus {
            exam_id: id.into(),
            state: v1::ExamState::Searching as i32,
            message: message.into(),
            elapsed_s: 1.5,
            ..Default::default()
        };
        let line = status_line(&status("EX-2", "in contact: level 1, layer 0"), "EX-2").expect("this exam");
        assert!(line.contains("Searching") && line.contains("in contact"), "{line}");
        assert_eq!(status_line(&status("EX-1", "measured 20.8 mm"), "EX-2"), None, "an earlier exam's");
        assert_eq!(status_line(&status("", "idle"), "EX-2"), None, "the idle planner's");
        assert_eq!(status_line(&status("EX-2", ""), "EX-2"), None);
    }
}
