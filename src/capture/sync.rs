//! Grouping frames of the booth's streams that were taken at the same moment.
//!
//! The three devices run on independent clocks' schedules (two webcams, a depth sensor, each
//! at its own ~30 fps phase), so a "moment" is a set of one frame per stream whose capture
//! times are close. Each frame of the reference stream is paired with the nearest frame of
//! every other stream, provided the two are within a tolerance (typically half a frame
//! interval) and that frame is not closer to another reference frame.

use std::collections::{BTreeMap, VecDeque};

use super::error::CaptureError;
use super::frame::{Frame, StreamRole};

/// One synchronised moment: a position in every stream's timestamp list.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SyncGroup {
    /// Capture time of the reference stream's frame.
    pub reference_ns: i64,
    /// Position in each stream's timestamp list.
    pub members: BTreeMap<StreamRole, usize>,
}

/// Result of grouping: complete groups, and the positions left out of every group.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct SyncReport {
    pub groups: Vec<SyncGroup>,
    pub unmatched: BTreeMap<StreamRole, Vec<usize>>,
}

impl SyncReport {
    /// Total number of frames that belong to no group.
    pub fn unmatched_count(&self) -> usize {
        self.unmatched.values().map(Vec::len).sum()
    }
}

/// Groups frames by nearest timestamp. `streams[0]` is the reference; every list must be
/// sorted by time. A group is reported only when every stream contributes a frame within
/// `tolerance_ns` of the reference frame; all other frames are listed as unmatched.
pub fn group_by_timestamp(
    streams: &[(StreamRole, &[i64])],
    tolerance_ns: i64,
) -> Result<SyncReport, CaptureError> {
    if tolerance_ns < 0 {
        return Err(CaptureError::InvalidParameter {
            name: "tolerance_ns",
            reason: "must not be negative".into(),
        });
    }
    for (role, times) in streams {
        if times.windows(2).any(|w| w[1] < w[0]) {
            return Err(CaptureError::StreamMismatch {
                stream: role.name().to_string(),
                reason: "timestamps are not sorted".into(),
            });
        }
        if streams.iter().filter(|(r, _)| r == role).count() > 1 {
            return Err(CaptureError::StreamMismatch {
                stream: role.name().to_string(),
                reason: "stream given twice".into(),
            });
        }
    }
    let Some(((reference_role, reference), others)) = streams.split_first() else {
        return Ok(SyncReport::default());
    };
    // For every other stream: reference position -> matched position.
    let mut matches: Vec<Vec<Option<usize>>> = Vec::with_capacity(others.len());
    for (_, times) in others {
        matches.push(match_nearest(reference, times, tolerance_ns));
    }
    let mut report = SyncReport::default();
    let mut used: Vec<Vec<bool>> = others.iter().map(|(_, t)| vec![false; t.len()]).collect();
    let mut reference_used = vec![false; reference.len()];
    for (position, &time) in reference.iter().enumerate() {
        let partners: Option<Vec<usize>> = matches.iter().map(|m| m[position]).collect();
        if let Some(partners) = partners {
            let mut members = BTreeMap::new();
            members.insert(*reference_role, position);
            for (stream, partner) in partners.into_iter().enumerate() {
                members.insert(others[stream].0, partner);
                used[stream][partner] = true;
            }
            reference_used[position] = true;
            report.groups.push(SyncGroup {
                reference_ns: time,
                members,
            });
        }
    }
    let unused = |flags: &[bool]| -> Vec<usize> {
        flags
            .iter()
            .enumerate()
            .filter(|(_, used)| !**used)
            .map(|(i, _)| i)
            .collect()
    };
    report
        .unmatched
        .insert(*reference_role, unused(&reference_used));
    for (stream, (role, _)) in others.iter().enumerate() {
        report.unmatched.insert(*role, unused(&used[stream]));
    }
    Ok(report)
}

/// Mutual nearest-neighbour matching between two sorted lists: reference frame `i` gets frame
/// `j` if `j` is the nearest to `i`, `i` is the nearest to `j`, and they are within tolerance.
fn match_nearest(reference: &[i64], times: &[i64], tolerance_ns: i64) -> Vec<Option<usize>> {
    let nearest = |list: &[i64], t: i64| -> Option<usize> {
        let split = list.partition_point(|&x| x < t);
        let before = split.checked_sub(1);
        let after = (split < list.len()).then_some(split);
        match (before, after) {
            (Some(b), Some(a)) => Some(if t - list[b] <= list[a] - t { b } else { a }),
            (b, a) => b.or(a),
        }
    };
    reference
        .iter()
        .enumerate()
        .map(|(i, &t)| {
            let j = nearest(times, t)?;
            let mutual = nearest(reference, times[j]) == Some(i);
            ((times[j] - t).abs() <= tolerance_ns && mutual).then_some(j)
        })
        .collect()
}

/// Groups frames as they arrive from live streams (the booth GUI, fusion): the online
/// counterpart of [`group_by_timestamp`].
///
/// A reference frame is decided once every other stream has delivered a frame later than the
/// reference time plus the tolerance, so no closer partner can still arrive; it is then paired
/// with the nearest frame of each stream within the tolerance, or counted as unmatched.
/// Buffers are bounded: a stream that runs ahead by more than `max_buffered` frames loses its
/// oldest ones (counted as unmatched), so a stalled stream cannot make memory grow.
#[derive(Debug)]
pub struct FrameSynchroniser {
    roles: Vec<StreamRole>,
    tolerance_ns: i64,
    max_buffered: usize,
    buffers: BTreeMap<StreamRole, VecDeque<Frame>>,
    unmatched: BTreeMap<StreamRole, u64>,
}

impl FrameSynchroniser {
    /// `roles[0]` is the reference stream.
    pub fn new(
        roles: &[StreamRole],
        tolerance_ns: i64,
        max_buffered: usize,
    ) -> Result<FrameSynchroniser, CaptureError> {
        if roles.is_empty() || tolerance_ns < 0 || max_buffered == 0 {
            return Err(CaptureError::InvalidParameter {
                name: "synchroniser",
                reason: "needs at least one role, a non-negative tolerance and a buffer".into(),
            });
        }
        for (i, role) in roles.iter().enumerate() {
            if roles[..i].contains(role) {
                return Err(CaptureError::StreamMismatch {
                    stream: role.name().to_string(),
                    reason: "stream given twice".into(),
                });
            }
        }
        Ok(FrameSynchroniser {
            roles: roles.to_vec(),
            tolerance_ns,
            max_buffered,
            buffers: roles.iter().map(|r| (*r, VecDeque::new())).collect(),
            unmatched: roles.iter().map(|r| (*r, 0)).collect(),
        })
    }

    /// Adds a frame of `role`; frames of one stream must arrive in time order.
    pub fn push(&mut self, role: StreamRole, frame: Frame) -> Result<(), CaptureError> {
        let mismatch = |reason: &str| CaptureError::StreamMismatch {
            stream: role.name().to_string(),
            reason: reason.to_string(),
        };
        let buffer = self
            .buffers
            .get_mut(&role)
            .ok_or_else(|| mismatch("not one of the synchronised streams"))?;
        if buffer
            .back()
            .is_some_and(|last| last.timestamp_ns > frame.timestamp_ns)
        {
            return Err(mismatch("frame is older than the previous one"));
        }
        buffer.push_back(frame);
        if buffer.len() > self.max_buffered {
            buffer.pop_front();
            *self.unmatched.entry(role).or_default() += 1;
        }
        Ok(())
    }

    /// The next complete group (one frame per role), if it can be decided yet.
    pub fn next_group(&mut self) -> Option<BTreeMap<StreamRole, Frame>> {
        let reference_role = self.roles[0];
        loop {
            let reference_ns = self.buffers[&reference_role].front()?.timestamp_ns;
            let horizon = reference_ns.saturating_add(self.tolerance_ns);
            let decided = self.roles[1..].iter().all(|role| {
                self.buffers[role]
                    .back()
                    .is_some_and(|last| last.timestamp_ns >= horizon)
            });
            if !decided {
                return None;
            }
            let mut partners = Vec::with_capacity(self.roles.len() - 1);
            for role in &self.roles[1..] {
                let buffer = &self.buffers[role];
                let nearest = (0..buffer.len())
                    .filter(|&i| (buffer[i].timestamp_ns - reference_ns).abs() <= self.tolerance_ns)
                    .min_by_key(|&i| (buffer[i].timestamp_ns - reference_ns).abs());
                partners.push(nearest);
            }
            let reference = self
                .buffers
                .get_mut(&reference_role)
                .and_then(VecDeque::pop_front)?;
            let complete = partners.iter().all(Option::is_some);
            let mut group = BTreeMap::new();
            for (role, partner) in self.roles[1..].iter().zip(partners) {
                let buffer = self.buffers.get_mut(role)?;
                // Frames older than the reference window can no longer match anything.
                let stale = match (complete, partner) {
                    (true, Some(position)) => position,
                    _ => buffer
                        .iter()
                        .take_while(|f| f.timestamp_ns < reference_ns - self.tolerance_ns)
                        .count(),
                };
                buffer.drain(..stale);
                *self.unmatched.entry(*role).or_default() += stale as u64;
                if complete {
                    group.insert(*role, buffer.pop_front()?);
                }
            }
            if complete {
                group.insert(reference_role, reference);
                return Some(group);
            }
            *self.unmatched.entry(reference_role).or_default() += 1;
        }
    }

    /// Frames of each role that were discarded without a group so far.
    pub fn unmatched(&self) -> &BTreeMap<StreamRole, u64> {
        &self.unmatched
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::capture::frame::FrameData;

    const MS: i64 = 1_000_000;

    #[test]
    fn groups_streams_with_jitter_and_reports_extra_frames() {
        // Depth at 30 fps; frontal offset by +4 ms; profile offset by −6 ms and missing frame 3;
        // frontal has one spurious extra frame between 5 and 6.
        let depth: Vec<i64> = (0..10).map(|k| k * 33 * MS).collect();
        let mut frontal: Vec<i64> = depth.iter().map(|t| t + 4 * MS).collect();
        frontal.insert(6, 5 * 33 * MS + 17 * MS);
        let profile: Vec<i64> = depth
            .iter()
            .enumerate()
            .filter(|(k, _)| *k != 3)
            .map(|(_, t)| t - 6 * MS)
            .collect();
        let report = group_by_timestamp(
            &[
                (StreamRole::Depth, &depth),
                (StreamRole::Frontal, &frontal),
                (StreamRole::Profile, &profile),
            ],
            16 * MS,
        )
        .unwrap();
        assert_eq!(report.groups.len(), 9);
        assert!(report.groups.iter().all(|g| g.members.len() == 3));
        for group in &report.groups {
            let d = depth[group.members[&StreamRole::Depth]];
            let f = frontal[group.members[&StreamRole::Frontal]];
            let p = profile[group.members[&StreamRole::Profile]];
            assert_eq!(f - d, 4 * MS);
            assert_eq!(p - d, -6 * MS);
        }
        assert_eq!(report.unmatched[&StreamRole::Depth], vec![3]);
        assert_eq!(report.unmatched[&StreamRole::Frontal], vec![3, 6]);
        assert!(report.unmatched[&StreamRole::Profile].is_empty());
    }

    #[test]
    fn frames_further_apart_than_tolerance_are_not_grouped() {
        let depth = [0, 33 * MS];
        let frontal = [20 * MS, 33 * MS + 20 * MS];
        let report = group_by_timestamp(
            &[(StreamRole::Depth, &depth), (StreamRole::Frontal, &frontal)],
            10 * MS,
        )
        .unwrap();
        assert!(report.groups.is_empty());
        assert_eq!(report.unmatched_count(), 4);
    }

    fn frame(timestamp_ns: i64) -> Frame {
        Frame {
            index: timestamp_ns as u64,
            timestamp_ns,
            width: 1,
            height: 1,
            data: FrameData::Depth16(vec![0].into()),
        }
    }

    #[test]
    fn online_synchroniser_agrees_with_offline_grouping() {
        let depth: Vec<i64> = (0..10).map(|k| k * 33 * MS).collect();
        let mut frontal: Vec<i64> = depth.iter().map(|t| t + 4 * MS).collect();
        frontal.insert(6, 5 * 33 * MS + 17 * MS);
        let profile: Vec<i64> = depth
            .iter()
            .enumerate()
            .filter(|(k, _)| *k != 3)
            .map(|(_, t)| t - 6 * MS)
            .collect();
        let streams = [
            (StreamRole::Depth, depth.as_slice()),
            (StreamRole::Frontal, frontal.as_slice()),
            (StreamRole::Profile, profile.as_slice()),
        ];
        let offline = group_by_timestamp(&streams, 16 * MS).unwrap();

        let mut online = FrameSynchroniser::new(
            &[StreamRole::Depth, StreamRole::Frontal, StreamRole::Profile],
            16 * MS,
            8,
        )
        .unwrap();
        // Frames arrive interleaved in time order, as from three live streams.
        let mut arrivals: Vec<(i64, StreamRole)> = streams
            .iter()
            .flat_map(|(role, times)| times.iter().map(move |t| (*t, *role)))
            .collect();
        arrivals.sort();
        let mut groups = Vec::new();
        for (t, role) in arrivals {
            online.push(role, frame(t)).unwrap();
            while let Some(group) = online.next_group() {
                groups.push(group);
            }
        }
        // The last reference frame cannot be decided until later frames arrive.
        assert_eq!(groups.len(), offline.groups.len() - 1);
        for (group, expected) in groups.iter().zip(&offline.groups) {
            for (role, position) in &expected.members {
                let times = streams.iter().find(|(r, _)| r == role).unwrap().1;
                assert_eq!(group[role].timestamp_ns, times[*position]);
            }
        }
        assert_eq!(online.unmatched()[&StreamRole::Depth], 1);
        assert_eq!(online.unmatched()[&StreamRole::Frontal], 2);
        assert_eq!(online.unmatched()[&StreamRole::Profile], 0);
    }

    #[test]
    fn online_synchroniser_memory_is_bounded_when_a_stream_stalls() {
        let mut online =
            FrameSynchroniser::new(&[StreamRole::Depth, StreamRole::Frontal], 10 * MS, 4).unwrap();
        for k in 0..100 {
            online.push(StreamRole::Depth, frame(k * 33 * MS)).unwrap();
            assert!(online.next_group().is_none());
        }
        assert_eq!(online.unmatched()[&StreamRole::Depth], 96);
        assert!(online.push(StreamRole::Depth, frame(0)).is_err());
        assert!(online.push(StreamRole::Profile, frame(0)).is_err());
    }

    #[test]
    fn unsorted_timestamps_are_rejected() {
        let depth = [10, 5];
        let err = group_by_timestamp(&[(StreamRole::Depth, &depth)], 1).unwrap_err();
        assert!(err.to_string().contains("depth"));
    }
}
