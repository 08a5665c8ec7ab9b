//! DrQ's random shift (Kostrikov, Yarats and Fergus 2020, "Image
//! Augmentation Is All You Need"): each sampled state's frames are padded
//! by `pad` pixels, the edge pixels repeated, and cropped back to their size
//! at a random offset, the same offset for all the frames of one state and
//! a fresh one for its next state. A Q-network from pixels then has to read
//! the scene, not where its pixels happen to lie; on Atari 100k this alone
//! took DQN from far behind to level with model-based methods. Off
//! (`augment_shift = 0`) unless a pixel config asks for it.

use rand::Rng;

/// Shifts one frame of `width` × `height` by `(dx, dy)` pixels, each in
/// `−pad..=pad`, into `out`: out(x, y) = frame(x + dx, y + dy), coordinates
/// clamped to the frame (the padding repeats the edge).
fn shift_frame(frame: &[u8], (width, height): (usize, usize), dx: isize, dy: isize, out: &mut [u8]) {
    let clamp = |v: isize, side: usize| v.clamp(0, side as isize - 1) as usize;
    for y in 0..height {
        let src = clamp(y as isize + dy, height) * width;
        for x in 0..width {
            out[y * width + x] = frame[src + clamp(x as isize + dx, width)];
        }
    }
}

/// Shifts every state of `states` (`[B, stack, height, width]`, row-major)
/// by its own random offset in `−pad..=pad` on each axis, drawn from `rng`.
pub fn random_shift(
    states: &mut [u8],
    (width, height): (usize, usize),
    stack: usize,
    pad: usize,
    rng: &mut impl Rng,
) {
    let frame_len = width * height;
    let state_len = stack * frame_len;
    if pad == 0 || state_len == 0 {
        return;
    }
    let mut scratch = vec![0u8; frame_len];
    let pad = pad as i64;
    for state in states.chunks_exact_mut(state_len) {
        let (dx, dy) = (
            rng.random_range(-pad..=pad) as isize,
            rng.random_range(-pad..=pad) as isize,
        );
        for frame in state.chunks_exact_mut(frame_len) {
            shift_frame(frame, (width, height), dx, dy, &mut scratch);
            frame.copy_from_slice(&scratch);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    /// A `width` × `height` frame whose pixel (x, y) is 10·y + x.
    fn ramp((width, height): (usize, usize)) -> Vec<u8> {
        (0..width * height)
            .map(|i| (10 * (i / width) + i % width) as u8)
            .collect()
    }

    #[test]
    fn a_shift_moves_the_frame_and_repeats_its_edge() {
        // 6 wide, 4 tall.
        let size = (6, 4);
        let mut out = vec![0; 24];
        shift_frame(&ramp(size), size, 2, -1, &mut out);
        // Row 0 reads row −1, clamped to row 0; column x reads x + 2.
        assert_eq!(&out[..6], &[2, 3, 4, 5, 5, 5]);
        assert_eq!(&out[6..12], &[2, 3, 4, 5, 5, 5]);
        assert_eq!(&out[18..], &[22, 23, 24, 25, 25, 25]);
        shift_frame(&ramp(size), size, 0, 0, &mut out);
        assert_eq!(out, ramp(size));
    }

    #[test]
    fn a_states_frames_share_one_offset_and_offsets_cover_the_range() {
        let (size, stack, pad) = ((8, 8), 3, 2);
        let mut rng = StdRng::seed_from_u64(4);
        let mut seen = std::collections::BTreeSet::new();
        for _ in 0..200 {
            // Frames 0, 1, 2 of the state differ: the ramp halved, plus 0, 60, 120.
            let state: Vec<u8> = (0..stack)
                .flat_map(|k| ramp(size).into_iter().map(move |v| v / 2 + 60 * k as u8))
                .collect();
            let mut shifted = state.clone();
            random_shift(&mut shifted, size, stack, pad, &mut rng);
            let found: Vec<(isize, isize)> = (0..stack)
                .map(|k| {
                    let frame = &state[k * 64..(k + 1) * 64];
                    let got = &shifted[k * 64..(k + 1) * 64];
                    let mut out = vec![0; 64];
                    let offsets = (-2..=2).flat_map(|dx| (-2..=2).map(move |dy| (dx, dy)));
                    offsets
                        .clone()
                        .find(|&(dx, dy)| {
                            shift_frame(frame, size, dx, dy, &mut out);
                            out == got
                        })
                        .expect("a shift within the pad")
                })
                .collect();
            assert!(
                found.iter().all(|&o| o == found[0]),
                "one offset per state: {found:?}"
            );
            seen.insert(found[0]);
        }
        assert_eq!(seen.len(), 25, "every offset in −2..=2 on both axes is drawn");
        let mut same = ramp(size);
        random_shift(&mut same, size, 1, 0, &mut rng);
        assert_eq!(same, ramp(size), "pad 0 leaves frames alone");
    }
}
