//! Undo/redo history of the document: a list of states with a cursor. Every entry keeps the
//! whole state it names (for the editor: the latent, the SDF and the mesh), so undo, redo and
//! jumping back never recompute anything.

/// One state in the history and what led to it.
#[derive(Clone, Debug)]
pub struct Entry<T> {
    /// What produced this state ("Open bench.obj", "Delete", ...).
    pub label: String,
    /// The state itself.
    pub state: T,
}

/// A linear history: entries `0..=current` are the past and present, the rest can be redone
/// until a new entry is pushed.
#[derive(Clone, Debug)]
pub struct History<T> {
    entries: Vec<Entry<T>>,
    current: usize,
}

impl<T> History<T> {
    /// A history holding only `state` (e.g. the opened shape).
    pub fn new(label: impl Into<String>, state: T) -> Self {
        Self {
            entries: vec![Entry {
                label: label.into(),
                state,
            }],
            current: 0,
        }
    }

    /// Appends a new present after the current entry, dropping what could be redone.
    pub fn push(&mut self, label: impl Into<String>, state: T) {
        self.entries.truncate(self.current + 1);
        self.entries.push(Entry {
            label: label.into(),
            state,
        });
        self.current = self.entries.len() - 1;
    }

    /// Replaces the whole history by a single entry (a new document).
    pub fn reset(&mut self, label: impl Into<String>, state: T) {
        *self = Self::new(label, state);
    }

    /// The present state.
    pub fn current(&self) -> &T {
        &self.entries[self.current].state
    }

    /// The index of the present entry.
    pub fn current_index(&self) -> usize {
        self.current
    }

    /// All entries, oldest first.
    pub fn entries(&self) -> &[Entry<T>] {
        &self.entries
    }

    /// Whether [`Self::undo`] would move.
    pub fn can_undo(&self) -> bool {
        self.current > 0
    }

    /// Whether [`Self::redo`] would move.
    pub fn can_redo(&self) -> bool {
        self.current + 1 < self.entries.len()
    }

    /// Steps back one entry; false at the oldest.
    pub fn undo(&mut self) -> bool {
        let moved = self.can_undo();
        if moved {
            self.current -= 1;
        }
        moved
    }

    /// Steps forward one entry; false at the newest.
    pub fn redo(&mut self) -> bool {
        let moved = self.can_redo();
        if moved {
            self.current += 1;
        }
        moved
    }

    /// Makes entry `index` the present (keeping the later ones for redo); false when out of
    /// range or already there.
    pub fn jump(&mut self, index: usize) -> bool {
        let moved = index < self.entries.len() && index != self.current;
        if moved {
            self.current = index;
        }
        moved
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn undo_redo_and_push_truncates_the_future() {
        let mut h = History::new("open", 0);
        assert!(!h.can_undo() && !h.can_redo());
        h.push("a", 1);
        h.push("b", 2);
        assert_eq!(*h.current(), 2);
        assert!(h.undo());
        assert_eq!(*h.current(), 1);
        assert!(h.undo());
        assert!(!h.undo());
        assert_eq!(*h.current(), 0);
        assert!(h.redo());
        assert_eq!(*h.current(), 1);
        h.push("c", 3);
        assert!(!h.can_redo());
        let labels: Vec<_> = h.entries().iter().map(|e| e.label.as_str()).collect();
        assert_eq!(labels, ["open", "a", "c"]);
    }

    #[test]
    fn jump_keeps_later_entries_for_redo() {
        let mut h = History::new("open", 0);
        h.push("a", 1);
        h.push("b", 2);
        assert!(h.jump(0));
        assert_eq!(*h.current(), 0);
        assert!(!h.jump(0));
        assert!(!h.jump(7));
        assert!(h.redo());
        assert!(h.redo());
        assert_eq!(*h.current(), 2);
        h.reset("new", 9);
        assert_eq!(h.entries().len(), 1);
        assert_eq!(*h.current(), 9);
    }
}
