//! Command intake: validates every command before it can reach the simulation and counts what
//! it rejects. Allocation-free; runs on the serving loop.

use geeco::msg::{Command, Gripper, Rejection, SeqTracker};

use crate::control::Action;

/// What became of one received command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Valid and answers the frame the robot waits for.
    Current(Action),
    /// Valid, but answers an earlier frame: it arrived after its step.
    Late(Action),
    /// Failed validation; never applied.
    Rejected(Rejection),
}

/// Per-episode command counters.
#[derive(Debug, Clone, Copy, Default)]
pub struct Counters {
    pub late: u32,
    pub missing: u32,
    pub rejected: u32,
    /// Rejections by `Rejection::index`.
    pub by_reason: [u32; Rejection::COUNT],
}

/// Validates commands for one episode.
#[derive(Debug, Default)]
pub struct Gate {
    seq: SeqTracker,
    pub counters: Counters,
}

impl Gate {
    /// Checks `cmd` against the episode and the frame (`obs_seq`) the robot waits for.
    pub fn check(&mut self, cmd: &Command, episode: u64, obs_seq: u64) -> Verdict {
        let verdict = self.classify(cmd, episode, obs_seq);
        match verdict {
            Verdict::Late(_) => self.counters.late += 1,
            Verdict::Rejected(r) => {
                self.counters.rejected += 1;
                self.counters.by_reason[r.index()] += 1;
            }
            Verdict::Current(_) => {}
        }
        verdict
    }

    fn classify(&mut self, cmd: &Command, episode: u64, obs_seq: u64) -> Verdict {
        if let Err(r) = cmd.validate() {
            return Verdict::Rejected(r);
        }
        if cmd.episode != episode {
            return Verdict::Rejected(Rejection::WrongEpisode {
                found: cmd.episode,
                expected: episode,
            });
        }
        if cmd.answers_seq > obs_seq || cmd.answers_seq == 0 {
            return Verdict::Rejected(Rejection::WrongSeq {
                found: cmd.answers_seq,
                expected: obs_seq,
            });
        }
        if let Err(r) = self.seq.accept(cmd.header.seq) {
            return Verdict::Rejected(r);
        }
        let grip = Gripper::from_i32(cmd.gripper).expect("validate() checked the gripper value");
        let action = Action::new(cmd.dee.map(f64::from), grip);
        if cmd.answers_seq == obs_seq {
            Verdict::Current(action)
        } else {
            Verdict::Late(action)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use geeco::msg::{MsgHeader, KIND_COMMAND};

    fn cmd(seq: u64, episode: u64, answers: u64, dee: [f32; 3], gripper: i32) -> Command {
        Command {
            header: MsgHeader::new(KIND_COMMAND, seq, 0),
            episode,
            answers_seq: answers,
            obs_capture_ns: 0,
            obs_receive_ns: 0,
            step: 0,
            flags: 0,
            dee,
            gripper,
            aux_ee: [0.0; 3],
            aux_obj: [0.0; 3],
            compute_ns: 0,
        }
    }

    #[test]
    fn bad_commands_are_rejected_and_counted() {
        let mut g = Gate::default();
        assert!(matches!(
            g.check(&cmd(1, 7, 3, [f32::NAN, 0.0, 0.0], 0), 7, 3),
            Verdict::Rejected(Rejection::NonFiniteCommand)
        ));
        assert!(matches!(
            g.check(&cmd(2, 7, 3, [1.5, 0.0, 0.0], 0), 7, 3),
            Verdict::Rejected(Rejection::CommandOutOfRange)
        ));
        assert!(matches!(
            g.check(&cmd(3, 7, 3, [0.0; 3], 5), 7, 3),
            Verdict::Rejected(Rejection::BadGripper { .. })
        ));
        assert!(matches!(
            g.check(&cmd(4, 8, 3, [0.0; 3], 0), 7, 3),
            Verdict::Rejected(Rejection::WrongEpisode { .. })
        ));
        assert!(matches!(
            g.check(&cmd(5, 7, 4, [0.0; 3], 0), 7, 3),
            Verdict::Rejected(Rejection::WrongSeq { .. })
        ));
        assert_eq!(g.counters.rejected, 5);
        assert_eq!(
            g.counters.by_reason[Rejection::CommandOutOfRange.index()],
            1
        );
    }

    #[test]
    fn current_late_and_replayed() {
        let mut g = Gate::default();
        let v = g.check(&cmd(10, 7, 3, [0.5, -0.5, 1.0], -1), 7, 3);
        assert_eq!(
            v,
            Verdict::Current(Action::new([0.5, -0.5, 1.0], Gripper::Close))
        );
        assert!(matches!(
            g.check(&cmd(11, 7, 2, [0.0; 3], 1), 7, 3),
            Verdict::Late(_)
        ));
        assert_eq!(g.counters.late, 1);
        // The same command message again: a replay.
        assert!(matches!(
            g.check(&cmd(11, 7, 3, [0.0; 3], 1), 7, 3),
            Verdict::Rejected(Rejection::RepeatedSeq { .. })
        ));
    }
}
