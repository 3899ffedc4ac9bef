//! Small text helpers shared by the command line and the library.

/// Splits a comma-separated list, trimming items and dropping empty ones.
///
/// ```
/// assert_eq!(lernr::core::text::split_list(" chair, couch ,, bed "), ["chair", "couch", "bed"]);
/// assert!(lernr::core::text::split_list(" , ").is_empty());
/// ```
pub fn split_list(text: &str) -> Vec<String> {
    text.split(',')
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .collect()
}
