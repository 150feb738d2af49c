//! Action sets: which button combinations an agent may press.

use serde::{Deserialize, Serialize};

/// One discrete action: a set of buttons held for the frame-skip tics.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Action {
    /// Short name, for logs and plots.
    pub name: String,
    /// The buttons held (engine names, e.g. `MOVE_FORWARD`).
    pub buttons: Vec<String>,
}

/// Which action set an environment uses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ActionSetKind {
    /// The paper's 13 actions (see [`paper_actions`]).
    #[default]
    Paper,
    /// One action per binary button of the scenario's own configuration
    /// (e.g. `basic`: move left, move right, attack).
    AllButtons,
}

/// The paper's 13 actions, in its three groups (Bhatti et al. 2016, Sec. 5,
/// "Action Space"). The paper names the groups but not the members; it chose
/// "the top 13 actions performed by humans". This is our reading of it:
///
/// 1. single keystrokes that move and shoot (7): forward, backward, turn
///    left, turn right, strafe left, strafe right, attack;
/// 2. two-key move-and-shoot combinations (4): forward, turn left, turn right
///    and strafe... each held with attack (strafing and turning while firing
///    are how humans aim in Doom; backing off while firing is rare in
///    recordings and is left out);
/// 3. weapon switching (2): next weapon, previous weapon (deathmatch levels
///    hand out weapons in arbitrary slots, so relative switching is the
///    general form).
///
/// Turning uses the binary TURN buttons (14.06 degrees per step at frame
/// skip 4); SPEED is never held.
pub fn paper_actions() -> Vec<Action> {
    let a = |name: &str, buttons: &[&str]| Action {
        name: name.to_owned(),
        buttons: buttons.iter().map(|b| (*b).to_owned()).collect(),
    };
    vec![
        // group i: single keystrokes
        a("forward", &["MOVE_FORWARD"]),
        a("backward", &["MOVE_BACKWARD"]),
        a("turn_left", &["TURN_LEFT"]),
        a("turn_right", &["TURN_RIGHT"]),
        a("strafe_left", &["MOVE_LEFT"]),
        a("strafe_right", &["MOVE_RIGHT"]),
        a("attack", &["ATTACK"]),
        // group ii: move + shoot
        a("forward_attack", &["MOVE_FORWARD", "ATTACK"]),
        a("turn_left_attack", &["TURN_LEFT", "ATTACK"]),
        a("turn_right_attack", &["TURN_RIGHT", "ATTACK"]),
        a("strafe_left_attack", &["MOVE_LEFT", "ATTACK"]),
        // group iii: weapon switching
        a("next_weapon", &["SELECT_NEXT_WEAPON"]),
        a("prev_weapon", &["SELECT_PREV_WEAPON"]),
    ]
}

/// A resolved action set: the engine buttons in use and each action as a
/// 0/1 vector over them.
#[derive(Clone, Debug, PartialEq)]
pub struct ActionSet {
    /// Buttons made available to the engine, in order.
    pub buttons: Vec<String>,
    /// The actions.
    pub actions: Vec<Action>,
}

/// Buttons that take a value instead of on/off: never part of a discrete set.
fn is_delta(button: &str) -> bool {
    button.ends_with("_DELTA")
}

impl ActionSet {
    /// Builds the set of the given kind; `scenario_buttons` are the buttons
    /// of the scenario's configuration (used by [`ActionSetKind::AllButtons`]).
    pub fn new(kind: ActionSetKind, scenario_buttons: &[String]) -> Self {
        let actions = match kind {
            ActionSetKind::Paper => paper_actions(),
            ActionSetKind::AllButtons => scenario_buttons
                .iter()
                .filter(|b| !is_delta(b))
                .map(|b| Action { name: b.to_lowercase(), buttons: vec![b.clone()] })
                .collect(),
        };
        let mut buttons: Vec<String> = Vec::new();
        for act in &actions {
            for b in &act.buttons {
                if !buttons.contains(b) {
                    buttons.push(b.clone());
                }
            }
        }
        Self { buttons, actions }
    }

    /// Number of actions.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// True when the set has no actions.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// Each action as a 0/1 vector over [`ActionSet::buttons`].
    pub fn vectors(&self) -> Vec<Vec<u8>> {
        self.actions.iter().map(|a| self.buttons.iter().map(|b| u8::from(a.buttons.contains(b))).collect()).collect()
    }

    /// Index of the action with this name.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.actions.iter().position(|a| a.name == name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_set_has_13_actions_in_three_groups() {
        let set = ActionSet::new(ActionSetKind::Paper, &[]);
        assert_eq!(set.len(), 13);
        let singles = set.actions.iter().filter(|a| a.buttons.len() == 1).count();
        let pairs = set.actions.iter().filter(|a| a.buttons.len() == 2).count();
        assert_eq!((singles, pairs), (9, 4)); // 7 moves/shots + 2 weapon switches
        assert!(set.actions.iter().filter(|a| a.buttons.len() == 2).all(|a| a.buttons.contains(&"ATTACK".to_owned())));
        let v = set.vectors();
        assert!(v.iter().all(|row| row.len() == set.buttons.len()));
        assert_eq!(v[set.index_of("forward_attack").unwrap()].iter().map(|&x| x as usize).sum::<usize>(), 2);
    }

    #[test]
    fn all_buttons_skips_delta_buttons() {
        let sb: Vec<String> = ["MOVE_LEFT", "ATTACK", "TURN_LEFT_RIGHT_DELTA"].iter().map(|s| s.to_string()).collect();
        let set = ActionSet::new(ActionSetKind::AllButtons, &sb);
        assert_eq!(set.buttons, vec!["MOVE_LEFT", "ATTACK"]);
        assert_eq!(set.len(), 2);
    }
}
