//! The cns-edit application: the command-line interface and the desktop editor.

pub mod assets;
pub mod autosave;
pub mod cli;
pub mod document;
pub mod editor;
pub mod engine_link;
pub mod files;
pub mod history;
pub mod notifications;
pub mod picking;
pub mod progress;
pub mod session;
pub mod settings;
pub mod tools;
pub mod viewport;
