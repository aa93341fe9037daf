//! One file per subcommand.

pub mod info;
pub mod metrics_iqm;
pub mod metrics_voc;
