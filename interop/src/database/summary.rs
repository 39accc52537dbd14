//! Counts per table for `gluemap db info`, computed with SQL aggregates (no blob is read).

use std::collections::BTreeMap;
use std::fmt;
use std::path::PathBuf;

use super::error::DbError;
use super::schema::{SchemaVersion, Table};
use super::types::{DescriptorType, TwoViewGeometryConfig, TwoViewGeometryConfigExt};
use super::Database;

/// Two-view geometries of one config: how many pairs, how many of them have inliers, and the
/// total number of inliers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ConfigCount {
    pub pairs: u64,
    pub pairs_with_inliers: u64,
    pub inliers: u64,
}

/// What a database holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DatabaseSummary {
    pub path: PathBuf,
    pub version: SchemaVersion,
    pub user_version: i64,
    pub cameras: u64,
    pub images: u64,
    pub rigs: u64,
    pub frames: u64,
    pub pose_priors: u64,
    /// Images with a keypoints row, total keypoints, most keypoints in one image.
    pub keypoint_images: u64,
    pub keypoints: u64,
    pub max_keypoints: u64,
    /// Images with a descriptors row, total descriptors.
    pub descriptor_images: u64,
    pub descriptors: u64,
    /// `descriptors.type` → number of images (3.x files: all SIFT).
    pub descriptor_types: BTreeMap<i64, u64>,
    /// Rows of `matches` and total raw matches.
    pub matched_pairs: u64,
    pub matches: u64,
    /// Rows of `two_view_geometries`, rows with at least one inlier, total inliers.
    pub verified_pairs: u64,
    pub pairs_with_inliers: u64,
    pub inlier_matches: u64,
    /// Raw `config` value → counts (see [`TwoViewGeometryConfig`] for the names).
    pub configs: BTreeMap<i64, ConfigCount>,
}

impl Database {
    /// Counts per table (see [`DatabaseSummary`]).
    pub fn summary(&self) -> Result<DatabaseSummary, DbError> {
        let triple = |sql: &str, ctx: &str| -> Result<(u64, u64, u64), DbError> {
            self.conn
                .query_row(sql, [], |r| Ok((r.get::<_, i64>(0)?, r.get::<_, i64>(1)?, r.get::<_, i64>(2)?)))
                .map(|(a, b, c)| (a.max(0) as u64, b.max(0) as u64, c.max(0) as u64))
                .map_err(|e| self.sql_err(ctx, e))
        };
        let (keypoint_images, keypoints, max_keypoints) =
            triple("SELECT COUNT(*), COALESCE(SUM(rows), 0), COALESCE(MAX(rows), 0) FROM keypoints", "summarising keypoints")?;
        let (descriptor_images, descriptors, _) =
            triple("SELECT COUNT(*), COALESCE(SUM(rows), 0), 0 FROM descriptors", "summarising descriptors")?;
        let (matched_pairs, matches, _) =
            triple("SELECT COUNT(*), COALESCE(SUM(rows), 0), 0 FROM matches", "summarising matches")?;
        let tvg = self.schema.two_view_table;
        let (verified_pairs, inlier_matches, pairs_with_inliers) = triple(
            &format!("SELECT COUNT(*), COALESCE(SUM(rows), 0), COALESCE(SUM(rows > 0), 0) FROM {tvg}"),
            "summarising two-view geometries",
        )?;

        let mut descriptor_types = BTreeMap::new();
        let type_col = if self.schema.descriptors_type { "type" } else { "0" };
        let mut stmt = self
            .conn
            .prepare(&format!("SELECT {type_col}, COUNT(*) FROM descriptors GROUP BY 1 ORDER BY 1"))
            .map_err(|e| self.sql_err("summarising descriptor types", e))?;
        let rows = stmt
            .query_map([], |r| Ok((r.get::<_, i64>(0)?, r.get::<_, i64>(1)?)))
            .map_err(|e| self.sql_err("summarising descriptor types", e))?;
        for row in rows {
            let (t, n) = row.map_err(|e| self.sql_err("summarising descriptor types", e))?;
            descriptor_types.insert(t, n.max(0) as u64);
        }

        let mut configs = BTreeMap::new();
        let mut stmt = self
            .conn
            .prepare(&format!(
                "SELECT config, COUNT(*), COALESCE(SUM(rows > 0), 0), COALESCE(SUM(rows), 0) FROM {tvg} GROUP BY config ORDER BY config"
            ))
            .map_err(|e| self.sql_err("summarising two-view configs", e))?;
        let rows = stmt
            .query_map([], |r| Ok((r.get::<_, i64>(0)?, r.get::<_, i64>(1)?, r.get::<_, i64>(2)?, r.get::<_, i64>(3)?)))
            .map_err(|e| self.sql_err("summarising two-view configs", e))?;
        for row in rows {
            let (c, pairs, with, inliers) = row.map_err(|e| self.sql_err("summarising two-view configs", e))?;
            configs.insert(
                c,
                ConfigCount {
                    pairs: pairs.max(0) as u64,
                    pairs_with_inliers: with.max(0) as u64,
                    inliers: inliers.max(0) as u64,
                },
            );
        }

        Ok(DatabaseSummary {
            path: self.path.clone(),
            version: self.schema.version(),
            user_version: self.schema.user_version,
            cameras: self.count_rows(Table::Cameras)?,
            images: self.count_rows(Table::Images)?,
            rigs: self.count_rows(Table::Rigs)?,
            frames: self.count_rows(Table::Frames)?,
            pose_priors: self.count_rows(Table::PosePriors)?,
            keypoint_images,
            keypoints,
            max_keypoints,
            descriptor_images,
            descriptors,
            descriptor_types,
            matched_pairs,
            matches,
            verified_pairs,
            pairs_with_inliers,
            inlier_matches,
            configs,
        })
    }
}

fn config_name(c: i64) -> String {
    match TwoViewGeometryConfig::from_i64(c) {
        Ok(k) => k.name().to_string(),
        Err(_) => format!("unknown({c})"),
    }
}

fn descriptor_type_name(t: i64) -> String {
    match i32::try_from(t).ok().and_then(DescriptorType::from_i32) {
        Some(k) => k.name().to_string(),
        None => format!("unknown({t})"),
    }
}

impl fmt::Display for DatabaseSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "database:          {}", self.path.display())?;
        writeln!(f, "schema:            {} (user_version {})", self.version, self.user_version)?;
        writeln!(f, "cameras:           {}", self.cameras)?;
        writeln!(f, "images:            {}", self.images)?;
        writeln!(f, "rigs:              {}", self.rigs)?;
        writeln!(f, "frames:            {}", self.frames)?;
        writeln!(f, "pose priors:       {}", self.pose_priors)?;
        writeln!(
            f,
            "keypoints:         {} in {} images (max {} per image)",
            self.keypoints, self.keypoint_images, self.max_keypoints
        )?;
        let types: Vec<String> =
            self.descriptor_types.iter().map(|(t, n)| format!("{} x{}", descriptor_type_name(*t), n)).collect();
        writeln!(f, "descriptors:       {} in {} images [{}]", self.descriptors, self.descriptor_images, types.join(", "))?;
        writeln!(f, "matched pairs:     {} ({} matches)", self.matched_pairs, self.matches)?;
        writeln!(
            f,
            "verified pairs:    {} ({} with inliers, {} inlier matches)",
            self.verified_pairs, self.pairs_with_inliers, self.inlier_matches
        )?;
        for (c, n) in &self.configs {
            writeln!(
                f,
                "  {:<20} {} pairs ({} with inliers, {} inliers)",
                config_name(*c),
                n.pairs,
                n.pairs_with_inliers,
                n.inliers
            )?;
        }
        Ok(())
    }
}
