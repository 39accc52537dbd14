//! `gluemap db info|import`.

use std::path::PathBuf;

use clap::Subcommand;
use gluemap_interop::database::{import_database, Database};

use crate::exit::{CliError, InputContext};

#[derive(Subcommand, Debug)]
pub enum DbCommand {
    /// Counts per table of a COLMAP database (3.x or 4.x schema).
    Info {
        #[arg(long, value_name = "DB")]
        database: PathBuf,
    },
    /// Validate a COLMAP database (3.x or 4.x) row by row and write it as a fresh 4.x database
    /// (trivial rigs and frames added where missing). The input is never modified; the output must not exist.
    Import {
        #[arg(long, value_name = "DB")]
        input: PathBuf,
        #[arg(long, value_name = "DB")]
        output: PathBuf,
    },
}

pub fn run(cmd: DbCommand) -> Result<(), CliError> {
    match cmd {
        DbCommand::Info { database } => {
            let db = Database::open_read_only(&database).bad_input()?;
            let summary = db.summary().bad_input()?;
            println!("{summary}");
            Ok(())
        }
        DbCommand::Import { input, output } => {
            let s = import_database(&input, &output).bad_input()?;
            println!(
                "imported {} ({:?} schema) -> {}: {} cameras, {} images, {} rigs ({} created), {} frames ({} created), \
                 {} pose priors, {} keypoint rows, {} descriptor rows, {} match rows, {} two-view geometries",
                input.display(),
                s.source_version,
                output.display(),
                s.cameras,
                s.images,
                s.rigs,
                s.created_rigs,
                s.frames,
                s.created_frames,
                s.pose_priors,
                s.keypoints,
                s.descriptors,
                s.matches,
                s.two_view_geometries
            );
            Ok(())
        }
    }
}
