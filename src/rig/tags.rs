//! Region tags: which part of the face a vertex or a feature point belongs to.
//!
//! Tags come in mutually exclusive pairs (upper / lower lip, upper / lower eyelid, left / right). A
//! feature point may influence a vertex unless the two carry opposite tags of some pair: that is how
//! the clustering keeps the upper lip's markers from moving the lower lip (the paper's future work).
//! `chin` has no opposite pair: it marks the chin feature point, whose falloff reaches further,
//! and which the regions clustering treats as the jaw's side, as the lower lip
//! (`deform::cluster::cluster`: no share of the upper lip).

/// A set of region tags, as bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Tags(pub u32);

impl Tags {
    pub const NONE: Tags = Tags(0);
    pub const UPPER_LIP: Tags = Tags(1 << 0);
    pub const LOWER_LIP: Tags = Tags(1 << 1);
    pub const UPPER_LID: Tags = Tags(1 << 2);
    pub const LOWER_LID: Tags = Tags(1 << 3);
    pub const LEFT: Tags = Tags(1 << 4);
    pub const RIGHT: Tags = Tags(1 << 5);
    /// The chin point (feature points only): the jaw's front, whose motion reaches down the neck.
    /// It has no opposite; the clustering gives it a longer reach ([`crate::deform::RegionReach`]).
    pub const CHIN: Tags = Tags(1 << 6);

    /// Every tag with its name as written in rig files.
    pub const NAMED: [(&'static str, Tags); 7] = [
        ("upper_lip", Tags::UPPER_LIP),
        ("lower_lip", Tags::LOWER_LIP),
        ("upper_lid", Tags::UPPER_LID),
        ("lower_lid", Tags::LOWER_LID),
        ("left", Tags::LEFT),
        ("right", Tags::RIGHT),
        ("chin", Tags::CHIN),
    ];

    /// The exclusive pairs.
    const PAIRS: [(Tags, Tags); 3] = [
        (Tags::UPPER_LIP, Tags::LOWER_LIP),
        (Tags::UPPER_LID, Tags::LOWER_LID),
        (Tags::LEFT, Tags::RIGHT),
    ];

    /// Looks a tag up by its rig-file name.
    pub fn from_name(name: &str) -> Option<Tags> {
        Self::NAMED
            .iter()
            .find(|(n, _)| *n == name)
            .map(|&(_, t)| t)
    }

    pub const fn union(self, other: Tags) -> Tags {
        Tags(self.0 | other.0)
    }

    pub const fn contains(self, other: Tags) -> bool {
        self.0 & other.0 == other.0
    }

    /// True when `self` and `other` carry opposite tags of an exclusive pair, i.e. a feature point
    /// tagged `self` must not influence a vertex tagged `other` (or the reverse).
    pub fn conflicts(self, other: Tags) -> bool {
        Self::PAIRS.iter().any(|&(a, b)| {
            (self.contains(a) && other.contains(b)) || (self.contains(b) && other.contains(a))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn opposite_tags_conflict_and_others_do_not() {
        let ul_left = Tags::UPPER_LIP.union(Tags::LEFT);
        assert!(ul_left.conflicts(Tags::LOWER_LIP));
        assert!(ul_left.conflicts(Tags::RIGHT));
        assert!(!ul_left.conflicts(Tags::UPPER_LIP));
        assert!(!ul_left.conflicts(Tags::NONE));
        assert!(!Tags::NONE.conflicts(Tags::LOWER_LID));
        assert!(Tags::LOWER_LID.conflicts(Tags::UPPER_LID.union(Tags::RIGHT)));
        assert_eq!(Tags::from_name("lower_lid"), Some(Tags::LOWER_LID));
        assert_eq!(Tags::from_name("chin"), Some(Tags::CHIN));
        assert_eq!(Tags::from_name("jaw"), None);
        assert!(!Tags::CHIN.conflicts(Tags::LOWER_LIP.union(Tags::UPPER_LIP)));
    }
}
