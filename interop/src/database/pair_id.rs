//! COLMAP's image-pair ids (`Database::ImagePairToPairId` / `PairIdToImagePair`).
//!
//! A pair of images is stored once, under `pair_id = min_id * 2147483647 + max_id`
//! (2147483647 = `kMaxNumImages` = 2³¹ − 1, the `images.image_id` CHECK bound). When a pair
//! is written or read as `(id1, id2)` with `id1 > id2`, COLMAP swaps the ids and swaps the two
//! columns of the match blob (and inverts the two-view geometry); see
//! [`should_swap_image_pair`].

use gluemap_core::scene::ImageId;

use super::error::DecodeError;

/// COLMAP's `kMaxNumImages` = 2³¹ − 1: image ids are in `[0, MAX_NUM_IMAGES)`.
pub const MAX_NUM_IMAGES: u64 = 2_147_483_647;

/// COLMAP's pair id type (`image_pair_t`).
pub type PairId = u64;

/// True when COLMAP stores the pair `(id1, id2)` swapped, i.e. `id1 > id2`.
#[inline]
pub fn should_swap_image_pair(image_id1: ImageId, image_id2: ImageId) -> bool {
    image_id1 > image_id2
}

/// `pair_id = min(id1, id2) * 2147483647 + max(id1, id2)` (symmetric in its arguments).
#[inline]
pub fn pair_id_from_image_ids(image_id1: ImageId, image_id2: ImageId) -> PairId {
    let (a, b) = if should_swap_image_pair(image_id1, image_id2) { (image_id2, image_id1) } else { (image_id1, image_id2) };
    MAX_NUM_IMAGES * a as u64 + b as u64
}

/// Inverse of [`pair_id_from_image_ids`]: `id2 = pair_id mod 2147483647`,
/// `id1 = (pair_id − id2) / 2147483647`, so `id1 ≤ id2` for every pair id COLMAP writes.
/// Fails when `id1` would not be a valid image id (`≥ 2147483647`).
pub fn image_ids_from_pair_id(pair_id: PairId) -> Result<(ImageId, ImageId), DecodeError> {
    let id2 = pair_id % MAX_NUM_IMAGES;
    let id1 = (pair_id - id2) / MAX_NUM_IMAGES;
    if id1 >= MAX_NUM_IMAGES {
        return Err(DecodeError::InvalidPairId {
            pair_id: i64::try_from(pair_id).unwrap_or(i64::MAX),
            reason: "its first image id is not below 2147483647",
        });
    }
    Ok((id1 as ImageId, id2 as ImageId))
}

/// Decodes a stored (signed SQLite) pair id into `(id1, id2)` with `id1 < id2`, as COLMAP
/// stores every pair; negative ids, `id1 ≥ id2` and out-of-range ids are errors.
pub fn decode_stored_pair_id(pair_id: i64) -> Result<(ImageId, ImageId), DecodeError> {
    if pair_id < 0 {
        return Err(DecodeError::InvalidPairId { pair_id, reason: "it is negative" });
    }
    let (id1, id2) = image_ids_from_pair_id(pair_id as u64)?;
    if id1 >= id2 {
        return Err(DecodeError::InvalidPairId {
            pair_id,
            reason: "it does not encode two distinct images with the smaller id first",
        });
    }
    Ok((id1, id2))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encoding_matches_colmap_formula() {
        assert_eq!(pair_id_from_image_ids(1, 2), 2_147_483_649);
        assert_eq!(pair_id_from_image_ids(2, 1), 2_147_483_649);
        assert_eq!(pair_id_from_image_ids(0, 0), 0);
        assert_eq!(pair_id_from_image_ids(3, 11), 3 * 2_147_483_647 + 11);
        // Values seen in a pycolmap 4.2.1 database of 11 images.
        assert_eq!(pair_id_from_image_ids(10, 11), 21_474_836_481);
        assert_eq!(pair_id_from_image_ids(2, 3), 4_294_967_297);
    }

    #[test]
    fn decoding_inverts_encoding_including_swap() {
        for &(a, b) in &[(1u32, 2u32), (7, 3), (0, 5), (2_147_483_645, 2_147_483_646), (123_456, 99)] {
            let id = pair_id_from_image_ids(a, b);
            let (x, y) = image_ids_from_pair_id(id).unwrap();
            assert_eq!((x, y), (a.min(b), a.max(b)));
            assert_eq!(should_swap_image_pair(a, b), a > b);
            assert_eq!(decode_stored_pair_id(id as i64).unwrap(), (x, y));
        }
    }

    #[test]
    fn invalid_pair_ids_are_errors() {
        assert!(matches!(decode_stored_pair_id(-1), Err(DecodeError::InvalidPairId { .. })));
        // Same image twice.
        assert!(decode_stored_pair_id(pair_id_from_image_ids(4, 4) as i64).is_err());
        // id1 > id2 is never written by COLMAP.
        assert!(decode_stored_pair_id(5 * MAX_NUM_IMAGES as i64 + 2).is_err());
        assert!(image_ids_from_pair_id(u64::MAX).is_err());
        assert!(decode_stored_pair_id(i64::MAX).is_err());
    }
}
