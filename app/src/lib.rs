//! The cns-edit application: the command-line interface and the desktop editor.

pub mod cli;
pub mod editor;
pub mod progress;
pub mod train_cmd;
pub mod viewport;
