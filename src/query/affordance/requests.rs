//! The 20 evaluation requests and what answers they accept.

#[allow(unused_imports)]
use super::*;

/// The 20 affordance requests of the evaluation, each with the answers accepted for it (object classes,
/// their synonyms and rooms where the request is done).
pub const EVAL_REQUESTS: [(&str, &[&str]); 20] = [
    (
        "Where can I wash my hands?",
        &["bathroom", "sink", "washbasin", "kitchen", "basin"],
    ),
    ("I want to take a nap", &["bedroom", "bed", "couch", "sofa"]),
    ("Where can I cook dinner?", &["kitchen", "oven", "stove"]),
    (
        "I want to watch a movie",
        &["living room", "tv", "television", "couch", "sofa"],
    ),
    (
        "Where do I keep food cold?",
        &["refrigerator", "fridge", "kitchen", "freezer"],
    ),
    (
        "I want to read a book",
        &[
            "bookshelf",
            "bookcase",
            "library",
            "couch",
            "sofa",
            "armchair",
            "bed",
            "lamp",
            "desk",
            "living room",
            "study",
        ],
    ),
    (
        "Where can I take a bath?",
        &["bathroom", "bathtub", "bath", "tub"],
    ),
    (
        "I need to use the toilet",
        &["bathroom", "toilet", "restroom", "lavatory"],
    ),
    ("Where can I sleep tonight?", &["bedroom", "bed"]),
    (
        "Where can I eat breakfast?",
        &["kitchen", "dining room", "dining table", "table"],
    ),
    (
        "I want a cup of coffee",
        &["kitchen", "cup", "mug", "coffee maker", "coffee machine"],
    ),
    (
        "Where can I work on my laptop?",
        &["desk", "office", "study", "table", "dining table"],
    ),
    (
        "Where can I hang my clothes?",
        &["wardrobe", "closet", "bedroom"],
    ),
    (
        "I want to water the plants",
        &[
            "potted plant",
            "plant",
            "plants",
            "garden",
            "balcony",
            "houseplant",
        ],
    ),
    (
        "Where can I sit with friends?",
        &[
            "living room",
            "couch",
            "sofa",
            "chair",
            "dining table",
            "dining room",
        ],
    ),
    ("Where can I bake a cake?", &["kitchen", "oven"]),
    ("I need more light to see", &["lamp", "light", "window"]),
    (
        "Where can I put my books?",
        &[
            "bookshelf",
            "bookcase",
            "shelf",
            "shelves",
            "library",
            "study",
        ],
    ),
    (
        "Where can I wash the dishes?",
        &["kitchen", "sink", "dishwasher"],
    ),
    (
        "I want to relax after a long day at work",
        &[
            "living room",
            "couch",
            "sofa",
            "bedroom",
            "bed",
            "armchair",
            "bathtub",
        ],
    ),
];

/// Whether any item of an answer is acceptable: an item equals an accepted answer, or contains one as whole
/// words ("kitchen sink" accepts "sink", "the living room" "living room"). Only in that direction: a part of an
/// accepted answer is not accepted ("room" for "living room"), nor are parts of words ("bath" for "bathtub").
pub fn acceptable(items: &[String], accepted: &[&str]) -> bool {
    items.iter().any(|item| {
        accepted.iter().any(|a| {
            let words: Vec<&str> = item.split_whitespace().collect();
            item == a
                || words
                    .windows(a.split_whitespace().count().max(1))
                    .any(|w| w.join(" ") == *a)
        })
    })
}
