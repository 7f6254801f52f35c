//! The cns-edit application: the command-line interface and the desktop editor.

pub mod assets;
pub mod cli;
pub mod document;
pub mod edit_cmd;
pub mod editor;
pub mod engine_link;
pub mod eval_cmd;
pub mod eval_recon_cmd;
pub mod export_cmd;
pub mod files;
pub mod history;
pub mod latent_cmd;
pub mod notifications;
pub mod picking;
pub mod progress;
pub mod render_cmd;
pub mod sample_cmd;
pub mod session;
pub mod tools;
pub mod train_cmd;
pub mod viewport;
