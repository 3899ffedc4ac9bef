//! The object label vocabulary: the object classes lernr's maps, simulator and household model speak of, and the
//! building surfaces, with the prompts their text embeddings are computed from.

use serde::{Deserialize, Serialize};

/// Object classes placed in simulated apartments. The first six are the Gibson ObjectNav classes of
/// Le-RNR-Map's Table 1; the others are household goals and the furniture that makes rooms look real.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectClass {
    Chair,
    Couch,
    PottedPlant,
    Bed,
    Toilet,
    Tv,
    Sink,
    Refrigerator,
    Oven,
    DiningTable,
    Bathtub,
    Bookshelf,
    Cup,
    Lamp,
    // Supporting furniture (not query goals of the paper, but in the ground truth).
    Wardrobe,
    Nightstand,
    CoffeeTable,
    TvStand,
    KitchenCabinet,
    Desk,
}

impl ObjectClass {
    /// Every class, in a fixed order.
    pub const ALL: [ObjectClass; 20] = [
        ObjectClass::Chair,
        ObjectClass::Couch,
        ObjectClass::PottedPlant,
        ObjectClass::Bed,
        ObjectClass::Toilet,
        ObjectClass::Tv,
        ObjectClass::Sink,
        ObjectClass::Refrigerator,
        ObjectClass::Oven,
        ObjectClass::DiningTable,
        ObjectClass::Bathtub,
        ObjectClass::Bookshelf,
        ObjectClass::Cup,
        ObjectClass::Lamp,
        ObjectClass::Wardrobe,
        ObjectClass::Nightstand,
        ObjectClass::CoffeeTable,
        ObjectClass::TvStand,
        ObjectClass::KitchenCabinet,
        ObjectClass::Desk,
    ];
    /// The six Gibson ObjectNav classes queried in the paper's Table 1.
    pub const OBJECTNAV: [ObjectClass; 6] = [
        ObjectClass::Chair,
        ObjectClass::Couch,
        ObjectClass::PottedPlant,
        ObjectClass::Bed,
        ObjectClass::Toilet,
        ObjectClass::Tv,
    ];

    /// Snake-case name, as in `scene.json` (`potted_plant`).
    pub fn name(self) -> &'static str {
        match self {
            ObjectClass::Chair => "chair",
            ObjectClass::Couch => "couch",
            ObjectClass::PottedPlant => "potted_plant",
            ObjectClass::Bed => "bed",
            ObjectClass::Toilet => "toilet",
            ObjectClass::Tv => "tv",
            ObjectClass::Sink => "sink",
            ObjectClass::Refrigerator => "refrigerator",
            ObjectClass::Oven => "oven",
            ObjectClass::DiningTable => "dining_table",
            ObjectClass::Bathtub => "bathtub",
            ObjectClass::Bookshelf => "bookshelf",
            ObjectClass::Cup => "cup",
            ObjectClass::Lamp => "lamp",
            ObjectClass::Wardrobe => "wardrobe",
            ObjectClass::Nightstand => "nightstand",
            ObjectClass::CoffeeTable => "coffee_table",
            ObjectClass::TvStand => "tv_stand",
            ObjectClass::KitchenCabinet => "kitchen_cabinet",
            ObjectClass::Desk => "desk",
        }
    }

    /// A natural-language name for prompts ("potted plant").
    pub fn phrase(self) -> String {
        self.name().replace('_', " ")
    }

    /// Another common name of the class, never used in training captions or labels (zero-shot tests of the
    /// text tower: "sofa" for couch, "fridge" for refrigerator).
    pub fn synonym(self) -> &'static str {
        match self {
            ObjectClass::Chair => "seat",
            ObjectClass::Couch => "sofa",
            ObjectClass::PottedPlant => "houseplant",
            ObjectClass::Bed => "mattress",
            ObjectClass::Toilet => "lavatory",
            ObjectClass::Tv => "television",
            ObjectClass::Sink => "washbasin",
            ObjectClass::Refrigerator => "fridge",
            ObjectClass::Oven => "stove",
            ObjectClass::DiningTable => "dinner table",
            ObjectClass::Bathtub => "bath",
            ObjectClass::Bookshelf => "bookcase",
            ObjectClass::Cup => "mug",
            ObjectClass::Lamp => "light",
            ObjectClass::Wardrobe => "closet",
            ObjectClass::Nightstand => "bedside table",
            ObjectClass::CoffeeTable => "cocktail table",
            ObjectClass::TvStand => "media console",
            ObjectClass::KitchenCabinet => "cupboard",
            ObjectClass::Desk => "writing table",
        }
    }

    /// Parses a snake-case class name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.name() == name)
    }
}

/// Building surfaces, labelled after the object classes.
pub const SURFACES: [&str; 3] = ["floor", "wall", "ceiling"];

/// Every label: object class phrases (in [`ObjectClass::ALL`] order), then [`SURFACES`].
pub fn label_vocabulary() -> Vec<String> {
    ObjectClass::ALL
        .iter()
        .map(|c| c.phrase())
        .chain(SURFACES.iter().map(|s| s.to_string()))
        .collect()
}

/// The prompt a label's text embedding is computed from ("a chair", "the floor").
pub fn label_prompt(label: &str) -> String {
    if SURFACES.contains(&label) {
        format!("the {label}")
    } else {
        format!("a {label}")
    }
}

/// [`label_prompt`] of every label of [`label_vocabulary`], in its order: what the household heads were
/// trained against.
pub fn label_prompts() -> Vec<String> {
    label_vocabulary().iter().map(|l| label_prompt(l)).collect()
}
