//! The paper's object classes and the one table that maps engine names to them.

use serde::{Deserialize, Serialize};

/// The five object classes the semantic map draws (Bhatti et al. 2016).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum ObjectClass {
    /// Any monster (the opponents in deathmatch).
    Monster,
    /// Medikits, stimpacks, health bonuses.
    HealthPack,
    /// Weapons that kill fast: rocket launcher, plasma rifle, super shotgun,
    /// chaingun, BFG.
    HighGradeWeapon,
    /// Ammunition for the high-grade weapons: rocket and cell boxes/packs.
    HighGradeAmmo,
    /// Every other weapon and ammunition pickup.
    OtherWeaponAmmo,
}

/// Engine object names and their classes. This is the single place where
/// that judgement is written down (which weapons count as "high-grade" is a
/// choice: the ones that out-damage the starting pistol and shotgun by far).
/// Names not listed here (the players themselves, armour, projectiles,
/// puffs, blood, teleport fog) are not drawn.
pub const OBJECT_TABLE: &[(&str, ObjectClass)] = &[
    ("Zombieman", ObjectClass::Monster),
    ("ShotgunGuy", ObjectClass::Monster),
    ("ChaingunGuy", ObjectClass::Monster),
    ("MarineChainsawVzd", ObjectClass::Monster),
    ("Demon", ObjectClass::Monster),
    ("Spectre", ObjectClass::Monster),
    ("DoomImp", ObjectClass::Monster),
    ("HellKnight", ObjectClass::Monster),
    ("BaronOfHell", ObjectClass::Monster),
    ("Cacodemon", ObjectClass::Monster),
    ("LostSoul", ObjectClass::Monster),
    ("Revenant", ObjectClass::Monster),
    ("Fatso", ObjectClass::Monster),
    ("Arachnotron", ObjectClass::Monster),
    ("PainElemental", ObjectClass::Monster),
    ("Archvile", ObjectClass::Monster),
    ("Cyberdemon", ObjectClass::Monster),
    ("SpiderMastermind", ObjectClass::Monster),
    ("WolfensteinSS", ObjectClass::Monster),
    ("Medikit", ObjectClass::HealthPack),
    ("Stimpack", ObjectClass::HealthPack),
    ("HealthBonus", ObjectClass::HealthPack),
    ("Soulsphere", ObjectClass::HealthPack),
    ("RocketLauncher", ObjectClass::HighGradeWeapon),
    ("PlasmaRifle", ObjectClass::HighGradeWeapon),
    ("SuperShotgun", ObjectClass::HighGradeWeapon),
    ("Chaingun", ObjectClass::HighGradeWeapon),
    ("BFG9000", ObjectClass::HighGradeWeapon),
    ("RocketBox", ObjectClass::HighGradeAmmo),
    ("RocketAmmo", ObjectClass::HighGradeAmmo),
    ("CellPack", ObjectClass::HighGradeAmmo),
    ("Cell", ObjectClass::HighGradeAmmo),
    ("Chainsaw", ObjectClass::OtherWeaponAmmo),
    ("Shotgun", ObjectClass::OtherWeaponAmmo),
    ("Pistol", ObjectClass::OtherWeaponAmmo),
    ("Clip", ObjectClass::OtherWeaponAmmo),
    ("ClipBox", ObjectClass::OtherWeaponAmmo),
    ("Shell", ObjectClass::OtherWeaponAmmo),
    ("ShellBox", ObjectClass::OtherWeaponAmmo),
    ("Backpack", ObjectClass::OtherWeaponAmmo),
];

impl ObjectClass {
    /// All classes, in a fixed order (their index is their id).
    pub const ALL: [ObjectClass; 5] = [
        ObjectClass::Monster,
        ObjectClass::HealthPack,
        ObjectClass::HighGradeWeapon,
        ObjectClass::HighGradeAmmo,
        ObjectClass::OtherWeaponAmmo,
    ];

    /// The class of an engine object name, or `None` for things not drawn.
    pub fn classify(name: &str) -> Option<Self> {
        OBJECT_TABLE.iter().find(|(n, _)| *n == name).map(|&(_, c)| c)
    }

    /// Stable index of the class in [`ObjectClass::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }

    /// Short lower-case name, used in files and JSON keys.
    pub fn name(self) -> &'static str {
        match self {
            ObjectClass::Monster => "monster",
            ObjectClass::HealthPack => "health",
            ObjectClass::HighGradeWeapon => "hg_weapon",
            ObjectClass::HighGradeAmmo => "hg_ammo",
            ObjectClass::OtherWeaponAmmo => "other",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_has_no_duplicate_names_and_known_answers() {
        for (i, (a, _)) in OBJECT_TABLE.iter().enumerate() {
            assert!(OBJECT_TABLE[i + 1..].iter().all(|(b, _)| a != b), "{a} listed twice");
        }
        assert_eq!(ObjectClass::classify("ShotgunGuy"), Some(ObjectClass::Monster));
        assert_eq!(ObjectClass::classify("CellPack"), Some(ObjectClass::HighGradeAmmo));
        assert_eq!(ObjectClass::classify("ClipBox"), Some(ObjectClass::OtherWeaponAmmo));
        assert_eq!(ObjectClass::classify("DoomPlayer"), None);
        assert_eq!(ObjectClass::classify("GreenArmor"), None);
        for (i, c) in ObjectClass::ALL.iter().enumerate() {
            assert_eq!(c.index(), i);
        }
    }
}
