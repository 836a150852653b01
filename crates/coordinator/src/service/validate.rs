//! What a result or a submit must satisfy before the state sees it.

use crate::job::{frame_bytes, JobSpec, Plan};
use crate::state::{bounded, ReportError};
use crate::Config;
use rackfocus_core::scene::Tonemap;
use rackfocus_proto::v1;
use rackfocus_proto::{decode_film, MAX_TILE};
use tonic::Status;

pub(super) fn report_status(e: ReportError) -> Status {
    match e {
        ReportError::UnknownJob(_) | ReportError::UnknownUnit { .. } => {
            Status::not_found(e.to_string())
        }
        ReportError::Mismatch(_) => Status::invalid_argument(e.to_string()),
        ReportError::NoSession(m) => Status::failed_precondition(m),
        ReportError::NoLease(m) => Status::permission_denied(m),
    }
}

/// Checks a result against its unit and decodes its sums; nothing is merged yet.
pub(super) fn validate_result(
    r: &v1::UnitResult,
    shape: &crate::state::UnitShape,
) -> Result<rackfocus_core::Film, ReportError> {
    let g = shape.region;
    let tile = r.tile.unwrap_or_default();
    let bad = |m: String| Err(ReportError::Mismatch(m));
    if r.scene_hash != shape.scene_hash {
        return Err(ReportError::NoLease(format!(
            "the result was traced from scene {:?}; unit {} of job {} is of scene {}",
            bounded(&r.scene_hash, 80),
            r.unit_id,
            r.job_id,
            shape.scene_hash
        )));
    }
    if r.frame != shape.frame
        || (tile.x0, tile.y0, tile.width, tile.height) != (g.x0, g.y0, g.width, g.height)
        || (r.s0, r.s1) != (g.s0, g.s1)
    {
        return bad(format!(
            "frame {} tile {}x{} at {},{} samples {}..{}; the unit is frame {} tile {}x{} at {},{} samples {}..{}",
            r.frame, tile.width, tile.height, tile.x0, tile.y0, r.s0, r.s1,
            shape.frame, g.width, g.height, g.x0, g.y0, g.s0, g.s1
        ));
    }
    if !r.trace_seconds.is_finite() || r.trace_seconds < 0.0 {
        return bad(format!("trace_seconds is {}", r.trace_seconds));
    }
    let film = decode_film(
        g.x0,
        g.y0,
        g.width,
        g.height,
        shape.aovs,
        &r.pixel_sums,
        &r.aov_sums,
    )
    .map_err(|e| ReportError::Mismatch(e.to_string()))?;
    let n = g.s1 - g.s0;
    let want = |i: usize| -> Option<u64> {
        let (x, y) = (i as u32 % g.width, i as u32 / g.width);
        match &shape.mask {
            Some(m) => Some(if m.get(x, y) { n } else { 0 }),
            None if shape.any_of => None,
            None => Some(n),
        }
    };
    let wrong = film
        .pixels
        .iter()
        .enumerate()
        .find(|(i, p)| match want(*i) {
            Some(w) => p.count != w,
            None => p.count != 0 && p.count != n,
        });
    if let Some((i, p)) = wrong {
        return bad(format!(
            "pixel ({}, {}) has {} samples, the unit has {} for it",
            g.x0 + i as u32 % g.width,
            g.y0 + i as u32 / g.width,
            p.count,
            want(i).map_or(format!("0 or {n}"), |w| w.to_string())
        ));
    }
    let invalid: u64 = film.pixels.iter().map(|p| p.invalid).sum();
    if invalid != r.invalid_samples {
        return bad(format!(
            "invalid_samples says {} but the sums hold {invalid}",
            r.invalid_samples
        ));
    }
    Ok(film)
}

/// The submit request's own fields, checked (the scene is checked by loading it).
pub(super) fn validate_submit(
    r: &v1::SubmitRequest,
    config: &Config,
) -> Result<(Plan, Option<Tonemap>), Status> {
    let tile = if r.tile == 0 { config.tile } else { r.tile };
    if tile > MAX_TILE {
        return Err(Status::invalid_argument(format!(
            "tile: {tile} pixels is more than the limit of {MAX_TILE}"
        )));
    }
    let spu = if r.samples_per_unit == 0 {
        config.samples_per_unit
    } else {
        r.samples_per_unit
    };
    let frames = if r.frames.is_empty() {
        vec![1]
    } else {
        r.frames.clone()
    };
    if frames.len() > config.max_job_frames {
        return Err(Status::invalid_argument(format!(
            "frames: {} frames is more than --max-job-frames {}",
            frames.len(),
            config.max_job_frames
        )));
    }
    if frames.contains(&0) {
        return Err(Status::invalid_argument(
            "frames: frame numbers count from 1",
        ));
    }
    let mut sorted = frames.clone();
    sorted.sort_unstable();
    if sorted.windows(2).any(|w| w[0] == w[1]) {
        return Err(Status::invalid_argument("frames: a frame is listed twice"));
    }
    let tonemap = match r.tonemap.as_str() {
        "" => None,
        "clamp" => Some(Tonemap::Clamp),
        "filmic" => Some(Tonemap::Filmic),
        t => {
            return Err(Status::invalid_argument(format!(
                "tonemap: {:?} is neither clamp nor filmic",
                bounded(t, 40)
            )))
        }
    };
    if r.exposure.is_some_and(|e| !e.is_finite()) {
        return Err(Status::invalid_argument(
            "exposure must be a finite number of stops",
        ));
    }
    if let Some(o) = &r.overrides {
        if o.focus_from.is_some() != o.focus_to.is_some() {
            return Err(Status::invalid_argument(
                "overrides: a focus pull needs both focus_from and focus_to",
            ));
        }
        if !o.ease.is_empty() && rackfocus_core::track::Interp::parse(&o.ease).is_none() {
            return Err(Status::invalid_argument(format!(
                "overrides: ease {:?} is none of step, linear, smooth, monotone",
                bounded(&o.ease, 40)
            )));
        }
    }
    let compression = match r.exr_compression.as_str() {
        "" => rackfocus_core::output::ExrCompression::default(),
        name => rackfocus_core::output::ExrCompression::from_name(name).ok_or_else(|| {
            Status::invalid_argument(format!(
                "exr_compression {:?} is none of none, rle, zips, zip, piz",
                bounded(name, 40)
            ))
        })?,
    };
    let plan = Plan {
        frames,
        tile,
        samples_per_unit: spu,
        preview: None,
        compression,
    };
    Ok((plan, tonemap))
}

/// Refuses a job that would pass the coordinator's limits, naming the flag that raises it.
pub(super) fn validate_size(spec: &JobSpec, config: &Config) -> Result<(), Status> {
    let l = &spec.layout;
    let units = l.units_per_frame() as u128 * spec.frames.len() as u128;
    if units > config.max_job_units as u128 {
        return Err(Status::resource_exhausted(format!(
            "the job has {units} units ({} tiles x {} sample ranges x {} frames), more than \
             --max-job-units {} allows; raise it, or use larger --samples-per-unit or --tile",
            l.tiles(),
            l.ranges(),
            spec.frames.len(),
            config.max_job_units
        )));
    }
    let bytes = frame_bytes(l, spec.aovs);
    if bytes > config.frame_budget() {
        return Err(Status::resource_exhausted(format!(
            "one frame of this job needs {} MiB while it is merged, more than a third of \
             --max-memory {} MiB; raise --max-memory, or render a smaller image",
            bytes >> 20,
            config.max_memory >> 20
        )));
    }
    Ok(())
}
