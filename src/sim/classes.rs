//! Object classes of the simulator and how catalogue entries map to them, with the deterministic
//! `train` / `eval` split of each class's models.

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::catalog::FurnitureEntry;
pub use crate::core::labels::ObjectClass;

/// Which models a scene may use: `train` models for training data, held-out `eval` models for evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    Train,
    Eval,
}

impl Split {
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Eval => "eval",
        }
    }
}

impl std::str::FromStr for Split {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "train" => Ok(Split::Train),
            "eval" => Ok(Split::Eval),
            other => Err(format!("unknown split {other:?} (expected train or eval)")),
        }
    }
}

fn has_word(text: &str, word: &str) -> bool {
    text.split(|c: char| !c.is_alphanumeric())
        .any(|w| w == word)
}

/// Catalogue names (lower case) that name a class exactly ("coffee table" is not a dining table, "tv stand"
/// not a TV).
const EXACT_NAMES: &[(ObjectClass, &[&str])] = &[
    (
        ObjectClass::CoffeeTable,
        &["coffee table", "glass table", "coffee table with drawer"],
    ),
    (
        ObjectClass::Nightstand,
        &[
            "bedside table",
            "nightstand",
            "chest",
            "dresser",
            "dresser with drawers",
        ],
    ),
    (
        ObjectClass::TvStand,
        &["tv stand", "tv unit", "television cabinet"],
    ),
    (
        ObjectClass::Tv,
        &["tv", "tv 16:9", "flat tv", "wall flat tv"],
    ),
    (
        ObjectClass::Cup,
        &["coffee cup", "cup", "coffee mug", "plastic cup"],
    ),
    (ObjectClass::Toilet, &["toilets unit", "toilet unit"]),
    (
        ObjectClass::Bathtub,
        &["bath", "fitted bath", "corner bathtub", "bathtub"],
    ),
    (
        ObjectClass::Sink,
        &[
            "washbasin",
            "washbasin with cabinet",
            "vanity",
            "double vanity",
            "sink",
            "sink cabinet",
        ],
    ),
    (
        ObjectClass::Refrigerator,
        &["refrigerator", "fridge", "large fridge", "fridge & freezer"],
    ),
    (
        ObjectClass::Oven,
        &["oven", "double oven", "cooker", "stove", "large stove"],
    ),
    (
        ObjectClass::Bookshelf,
        &["bookcase", "full bookcase", "filled bookcase"],
    ),
    (ObjectClass::Wardrobe, &["wardrobe", "cupboard"]),
    (
        ObjectClass::KitchenCabinet,
        &[
            "lower cabinet",
            "kitchen cabinet",
            "drawers cabinet",
            "small lower cabinet",
        ],
    ),
    (ObjectClass::Desk, &["desk", "wooden desk", "desk table"]),
    (
        ObjectClass::Lamp,
        &[
            "lamp",
            "desk lamp",
            "little lamp",
            "floor uplight",
            "work lamp",
            "pedestal vase lamp",
        ],
    ),
];

/// Maps a catalogue entry to a class by its name (and, for ambiguous names, its category), or `None` for
/// furniture the simulator does not place (doors, windows, people, vehicles, outdoor things, small items).
pub fn classify(entry: &FurnitureEntry) -> Option<ObjectClass> {
    use ObjectClass::*;
    if entry.door_or_window {
        return None;
    }
    let name = entry.name.to_lowercase();
    let category = entry.category.to_lowercase();
    let outdoor = matches!(
        category.as_str(),
        "exterior" | "vehicles" | "characters" | "staircases"
    );
    let any = |words: &[&str]| words.iter().any(|w| has_word(&name, w));
    if outdoor {
        return None;
    }
    if let Some((class, _)) = EXACT_NAMES
        .iter()
        .find(|(_, names)| names.contains(&name.as_str()))
    {
        return Some(*class);
    }
    if any(&["sofa", "couch"]) {
        return Some(Couch);
    }
    if any(&[
        "plant",
        "ficus",
        "yucca",
        "cactus",
        "bamboo",
        "orchids",
        "spathiphyllum",
        "bonsai",
    ]) {
        return Some(PottedPlant);
    }
    if (has_word(&name, "bed") || name == "iron bed")
        && !any(&["baby", "hospital", "bunk", "loft", "sofa"])
        && !name.contains("mattress")
    {
        return Some(Bed);
    }
    if any(&["chair", "armchair"])
        && !any(&[
            "baby",
            "high",
            "wheelchair",
            "deck",
            "beach",
            "relax",
            "child",
            "class",
            "folding",
            "bar",
        ])
    {
        return Some(Chair);
    }
    if any(&["table"])
        && !any(&[
            "technical",
            "pool",
            "tennis",
            "fan",
            "football",
            "changing",
            "cafe",
            "folding",
            "bar",
            "bedside",
            "coffee",
        ])
        && !name.contains("tablecloth")
    {
        return Some(DiningTable);
    }
    None
}

/// A couch lower than this is an opened sofa bed ([`misfit`]), centimetres.
pub(crate) const MIN_COUCH_HEIGHT_CM: f64 = 60.0;
/// Wider than this, a "chest" or "dresser" is a chest of drawers, not a bedside table, centimetres.
pub(crate) const MAX_NIGHTSTAND_WIDTH_CM: f64 = 80.0;
/// Dining tables stand this tall (lower: a child's or a living-room table; higher: a dressing table with its
/// mirror), centimetres.
pub(crate) const DINING_TABLE_HEIGHT_CM: std::ops::RangeInclusive<f64> = 60.0..=100.0;
/// Coffee tables are lower than this (a "glass table" 75 cm tall is a dining table), centimetres.
pub(crate) const MAX_COFFEE_TABLE_HEIGHT_CM: f64 = 60.0;

/// Why a held-out model that [`classify`] gives `class` is still left out of `eval` scenes
/// ([`Vocabulary::left_out`]), or `None` when it fits: its shape is another class's (or none of the
/// vocabulary's), so its label would test the wrong thing. Catalogue names are loose — "Glass table" is a
/// coffee table in one library and a dining table 75 cm tall in another, "Opened convertible sofa" a mattress
/// on the floor — so the rules look at the catalogue size.
pub fn misfit(class: ObjectClass, entry: &FurnitureEntry) -> Option<String> {
    use ObjectClass::*;
    match class {
        Couch if entry.height_cm < MIN_COUCH_HEIGHT_CM => Some(format!(
            "an opened sofa bed (under {MIN_COUCH_HEIGHT_CM} cm tall): a bed's shape"
        )),
        Bed if has_word(&entry.name.to_lowercase(), "day") => {
            Some("a day bed: a sofa's shape".into())
        }
        Nightstand if entry.width_cm > MAX_NIGHTSTAND_WIDTH_CM => Some(format!(
            "a chest of drawers (over {MAX_NIGHTSTAND_WIDTH_CM} cm wide), not a bedside table"
        )),
        DiningTable if !DINING_TABLE_HEIGHT_CM.contains(&entry.height_cm) => Some(format!(
            "not at dining height ({}-{} cm): a child's or living-room table, or a dressing table",
            DINING_TABLE_HEIGHT_CM.start(),
            DINING_TABLE_HEIGHT_CM.end()
        )),
        CoffeeTable if entry.height_cm > MAX_COFFEE_TABLE_HEIGHT_CM => Some(format!(
            "at dining height (over {MAX_COFFEE_TABLE_HEIGHT_CM} cm tall), not a coffee table"
        )),
        _ => None,
    }
}

/// The split a model belongs to: models of one class sorted by the SHA-256 of their catalogue id; every third
/// (positions 1, 4, 7, …) is held out for `eval`, so each class with two or more models has both splits and
/// the split never changes when other classes gain models.
pub(crate) fn split_of(class_models: &[&FurnitureEntry], id: &str) -> Option<Split> {
    let mut keyed: Vec<(String, &str)> = class_models
        .iter()
        .map(|e| (hex_sha256(&e.id), e.id.as_str()))
        .collect();
    keyed.sort();
    let position = keyed.iter().position(|(_, i)| *i == id)?;
    if keyed.len() >= 2 && position % 3 == 1 {
        Some(Split::Eval)
    } else {
        Some(Split::Train)
    }
}

fn hex_sha256(text: &str) -> String {
    Sha256::digest(text.as_bytes())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// One model usable in scenes.
#[derive(Debug, Clone)]
pub struct ClassModel {
    pub class: ObjectClass,
    pub split: Split,
    pub entry: FurnitureEntry,
}

/// Models per class and split, in catalogue order.
#[derive(Debug, Clone, Default)]
pub struct Vocabulary {
    pub models: Vec<ClassModel>,
    /// Held-out models [`classify`] gives a class but [`misfit`] leaves out of `eval` scenes, with the reason,
    /// so the evaluation's ground truth names what a model looks like. They still take their place in their
    /// class's split order, so leaving them out changes no other model's split. Training keeps its misfits:
    /// a loose label there is a modelling choice, and leaving them out too was measured to lose held-out
    /// accuracy (`models/household-vl.md`).
    pub left_out: Vec<(ClassModel, String)>,
}

impl Vocabulary {
    /// Classifies every entry, splits each class and sets the held-out [`misfit`]s aside.
    pub fn new(furniture: &[FurnitureEntry]) -> Self {
        let classified: Vec<(ObjectClass, &FurnitureEntry)> = furniture
            .iter()
            .filter_map(|e| classify(e).map(|c| (c, e)))
            .collect();
        let (mut models, mut left_out) = (Vec::new(), Vec::new());
        for class in ObjectClass::ALL {
            let members: Vec<&FurnitureEntry> = classified
                .iter()
                .filter(|(c, _)| *c == class)
                .map(|(_, e)| *e)
                .collect();
            for entry in &members {
                if let Some(split) = split_of(&members, &entry.id) {
                    let model = ClassModel {
                        class,
                        split,
                        entry: (*entry).clone(),
                    };
                    match misfit(class, entry) {
                        Some(reason) if split == Split::Eval => left_out.push((model, reason)),
                        _ => models.push(model),
                    }
                }
            }
        }
        Self { models, left_out }
    }

    /// The vocabulary of an asset library: Sweet Home 3D's models split as [`Vocabulary::new`] does, then the
    /// training-only furniture of [`AssetLibrary::extra`](super::catalog::AssetLibrary::extra) appended in the
    /// train split with the class its library gives it. Appending leaves every Sweet Home 3D model's index,
    /// split and the held-out set as they were, so evaluation scenes do not change.
    pub fn of_library(library: &super::catalog::AssetLibrary) -> Self {
        let mut vocab = Self::new(&library.furniture);
        vocab.append_training(&library.extra);
        vocab
    }

    /// Appends training-only models (each with its library's class; entries without one are classified by
    /// name, and skipped when that gives none).
    pub fn append_training(&mut self, extra: &[FurnitureEntry]) {
        for entry in extra {
            if let Some(class) = entry.class.or_else(|| classify(entry)) {
                self.models.push(ClassModel {
                    class,
                    split: Split::Train,
                    entry: entry.clone(),
                });
            }
        }
    }

    /// The models of a class in a split (empty when the class has no model there: scenes then leave it out,
    /// never borrowing a model from the other split).
    pub fn models_of(&self, class: ObjectClass, split: Split) -> Vec<&ClassModel> {
        self.models
            .iter()
            .filter(|m| m.class == class && m.split == split)
            .collect()
    }

    /// Counts per class: `(class, train, eval)`.
    pub fn counts(&self) -> Vec<(ObjectClass, usize, usize)> {
        ObjectClass::ALL
            .into_iter()
            .map(|c| {
                (
                    c,
                    self.models_of(c, Split::Train).len(),
                    self.models_of(c, Split::Eval).len(),
                )
            })
            .collect()
    }
}
