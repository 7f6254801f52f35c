//! The editor's end-to-end tests, one test binary (each binary links the whole app, so one
//! binary instead of eight keeps the suite's build small and its links few): the three
//! journeys and the viewport handles (`journeys`), commands, palette, settings and screenshots
//! (`commands`), honest limits (`limits`), the Select-part tool (`parts`), the preview
//! renderer (`preview`), crash recovery (`recovery`), the slatted bench's edits (`slatted`)
//! and Symmetric mode (`symmetry`).

mod commands;
mod journeys;
mod limits;
mod parts;
mod preview;
mod recovery;
mod slatted;
mod symmetry;
