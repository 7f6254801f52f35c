//! The cns-edit application: the command-line interface and the desktop editor.

pub mod assets;
pub mod cli;
pub mod edit_cmd;
pub mod editor;
pub mod eval_recon_cmd;
pub mod export_cmd;
pub mod latent_cmd;
pub mod progress;
pub mod render_cmd;
pub mod sample_cmd;
pub mod train_cmd;
pub mod viewport;
