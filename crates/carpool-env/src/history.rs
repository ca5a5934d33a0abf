//! Observation history (`observation.history_steps` = k): the past frames an env's
//! observation row carries after its own components, written by the task into the step's
//! buffer, so that a policy sees the last k steps without a frame stack of its own.
//!
//! With k > 0, an observation of D components and actions of A components, a row is
//!
//! `[observation (D) | frame t−k | … | frame t−1 | history_valid_frames]`
//!
//! where frame t−j is the observation the policy was given j steps earlier (D values,
//! exactly as it was returned: normalized and with its noise when the task has them;
//! named `<name>@t-j`) followed by the action that answered it (A values, clamped to
//! [−1, 1] as the actuator reads them, 0 where the `zero` non-finite policy zeroed one;
//! named `action_<name>@t-j`), and `history_valid_frames` counts the frames that are real
//! (0 to k, as a float). A reset empties the history: every frame is zero and the count 0;
//! each step then adds one frame (the newest last) until k are kept. The frames that are
//! not real are the oldest ones. With k = 0 the row is the observation alone.
//!
//! Autoreset: the observation a reset returns has an empty history (next_step: the step
//! after a done; same_step: the returned observation, while the final observation keeps
//! the ended episode's history).

/// Where the history sits in an observation row, and what a frame holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HistoryLayout {
    /// Frames kept, k (0: none).
    pub steps: usize,
    /// Components of the observation proper, D (the row's first D values; each frame's
    /// first D).
    pub obs_dim: usize,
    /// Action components of a frame, A.
    pub action_dim: usize,
}

/// Name of the count of real frames (the row's last value when k > 0).
pub const VALID_FRAMES_NAME: &str = "history_valid_frames";

impl HistoryLayout {
    /// Values of one frame, D + A.
    pub fn frame_dim(&self) -> usize {
        self.obs_dim + self.action_dim
    }

    /// Values the history adds after the observation: k frames and the count (0 when k = 0).
    pub fn dim(&self) -> usize {
        if self.steps == 0 { 0 } else { self.steps * self.frame_dim() + 1 }
    }

    /// Names of the values the history adds, in row order, from the observation's
    /// `obs_names` (D) and the action's `action_names` (A).
    pub fn names(&self, obs_names: &[String], action_names: &[String]) -> Vec<String> {
        let mut names = Vec::with_capacity(self.dim());
        for j in (1..=self.steps).rev() {
            names.extend(obs_names.iter().map(|n| format!("{n}@t-{j}")));
            names.extend(action_names.iter().map(|n| format!("action_{n}@t-{j}")));
        }
        if self.steps > 0 {
            names.push(VALID_FRAMES_NAME.to_owned());
        }
        names
    }

    /// The history's values from the observation's `obs` (D per frame), the actions'
    /// `action` (A per frame) and the count's `count`, in row order (bounds and scales).
    pub fn expand<T: Copy>(&self, obs: &[T], action: &[T], count: T) -> Vec<T> {
        let mut out = Vec::with_capacity(self.dim());
        for _ in 0..self.steps {
            out.extend_from_slice(obs);
            out.extend_from_slice(action);
        }
        if self.steps > 0 {
            out.push(count);
        }
        out
    }
}

/// One env's history: the observation it was given last and the ring of its last k
/// frames.
#[derive(Debug, Clone, Default)]
pub struct FrameHistory {
    /// The last observation (D values), then k frames (D + A each) as a ring whose
    /// oldest frame is at `head`.
    buf: Vec<f32>,
    /// Ring slot of the oldest frame (the next to be replaced).
    head: usize,
    /// Real frames, at most k.
    valid: usize,
}

impl FrameHistory {
    /// An empty history of `layout` (no storage when k = 0).
    pub fn new(layout: &HistoryLayout) -> Self {
        let len = if layout.steps == 0 { 0 } else { layout.obs_dim + layout.steps * layout.frame_dim() };
        Self { buf: vec![0.0; len], head: 0, valid: 0 }
    }

    /// Starts a new episode whose first observation is `row[..D]`: every frame zero,
    /// none real; writes that into `row[D..]`. Nothing when k = 0.
    pub fn reset(&mut self, layout: &HistoryLayout, row: &mut [f32]) {
        if layout.steps == 0 {
            return;
        }
        let d = layout.obs_dim;
        let (obs, hist) = row.split_at_mut(d);
        let (last, ring) = self.buf.split_at_mut(d);
        last.copy_from_slice(obs);
        ring.fill(0.0);
        hist.fill(0.0);
        self.head = 0;
        self.valid = 0;
    }

    /// A step answered the last observation with `action` (A values, finite) and gave
    /// the observation `row[..D]`: adds the frame (last observation, action clamped to
    /// [−1, 1]) as the newest and writes the frames, oldest first, and the count into
    /// `row[D..]`. Nothing when k = 0.
    pub fn push(&mut self, layout: &HistoryLayout, action: &[f32], row: &mut [f32]) {
        let k = layout.steps;
        if k == 0 {
            return;
        }
        let (d, f) = (layout.obs_dim, layout.frame_dim());
        let (last, ring) = self.buf.split_at_mut(d);
        let slot = &mut ring[self.head * f..(self.head + 1) * f];
        slot[..d].copy_from_slice(last);
        for (s, a) in slot[d..].iter_mut().zip(&action[..layout.action_dim]) {
            *s = a.clamp(-1.0, 1.0);
        }
        self.head = (self.head + 1) % k;
        self.valid = (self.valid + 1).min(k);

        let (obs, hist) = row.split_at_mut(d);
        let (frames, count) = hist.split_at_mut(k * f);
        let split = self.head * f;
        let (older, newer) = ring.split_at(split);
        frames[..newer.len()].copy_from_slice(newer);
        frames[newer.len()..].copy_from_slice(older);
        count[0] = self.valid as f32;
        last.copy_from_slice(obs);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LAYOUT: HistoryLayout = HistoryLayout { steps: 3, obs_dim: 2, action_dim: 1 };

    /// A row of `LAYOUT` whose observation is `[x, -x]`.
    fn row(x: f32) -> Vec<f32> {
        let mut r = vec![f32::NAN; LAYOUT.obs_dim + LAYOUT.dim()];
        r[0] = x;
        r[1] = -x;
        r
    }

    #[test]
    fn frames_come_oldest_first_and_padding_is_counted() {
        let mut h = FrameHistory::new(&LAYOUT);
        let mut r = row(1.0);
        h.reset(&LAYOUT, &mut r);
        assert_eq!(r, [1.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let mut r = row(2.0);
        h.push(&LAYOUT, &[0.5], &mut r);
        assert_eq!(r, [2.0, -2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, -1.0, 0.5, 1.0]);
        let mut r = row(3.0);
        h.push(&LAYOUT, &[7.0], &mut r);
        assert_eq!(r, [3.0, -3.0, 0.0, 0.0, 0.0, 1.0, -1.0, 0.5, 2.0, -2.0, 1.0, 2.0]);
        for x in [4.0, 5.0] {
            let mut r = row(x);
            h.push(&LAYOUT, &[-x / 10.0], &mut r);
        }
        let mut r = row(6.0);
        h.push(&LAYOUT, &[-2.0], &mut r);
        assert_eq!(r, [6.0, -6.0, 3.0, -3.0, -0.4, 4.0, -4.0, -0.5, 5.0, -5.0, -1.0, 3.0]);
        let mut r = row(9.0);
        h.reset(&LAYOUT, &mut r);
        assert_eq!(&r[2..], &[0.0; 10]);
    }

    #[test]
    fn names_follow_the_rows() {
        let obs = ["a".to_owned(), "b".to_owned()];
        let names = LAYOUT.names(&obs, &["steer".to_owned()]);
        assert_eq!(names.len(), LAYOUT.dim());
        assert_eq!(names[..3], ["a@t-3", "b@t-3", "action_steer@t-3"]);
        assert_eq!(names[6..], ["a@t-1", "b@t-1", "action_steer@t-1", VALID_FRAMES_NAME]);
        let none = HistoryLayout { steps: 0, ..LAYOUT };
        assert!(none.names(&obs, &[]).is_empty() && none.dim() == 0);
        let mut r = row(1.0);
        r.truncate(2);
        FrameHistory::new(&none).push(&none, &[1.0], &mut r);
        assert_eq!(r, [1.0, -1.0]);
    }
}
