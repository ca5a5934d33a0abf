//! Top-down pictures of one env: the road, its lane edges and dashed centreline, the
//! vehicle body at its heading with its front wheels at the steering angle, and its
//! recent path, drawn with tiny-skia into an RGBA pixmap. The view follows the vehicle
//! (north up, x to the right).
//!
//! Rendering reads a [`VehicleSnapshot`] and the env's [`Road`]; it is never on the step
//! path of the batch. The caller keeps the recent path (a few hundred positions).

use tiny_skia::{Color, FillRule, LineCap, LineJoin, Paint, PathBuilder, Pixmap, Stroke, StrokeDash, Transform};

use crate::lane_keeping::VehicleSnapshot;
use crate::road::Road;

/// Front overhang beyond the front axle drawn for the body, m.
pub const FRONT_OVERHANG_M: f64 = 0.9;
/// Rear overhang behind the rear axle, m.
pub const REAR_OVERHANG_M: f64 = 1.0;

/// Size and scale of a picture.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Width, px.
    pub width_px: u32,
    /// Height, px.
    pub height_px: u32,
    /// Width of the view, m (the height follows the aspect ratio).
    pub view_m: f64,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self { width_px: 400, height_px: 400, view_m: 60.0 }
    }
}

/// Why a picture could not be drawn.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RenderError {
    /// A zero or huge size, or a non-positive view.
    #[error("render: invalid {what} = {value} ({reason})")]
    Invalid { what: &'static str, value: String, reason: &'static str },
}

impl RenderOptions {
    /// Checks the sizes (1..=4096 px, view > 0 m and finite).
    pub fn validate(&self) -> Result<(), RenderError> {
        for (what, v) in [("width_px", self.width_px), ("height_px", self.height_px)] {
            if !(1..=4096).contains(&v) {
                return Err(RenderError::Invalid { what, value: v.to_string(), reason: "must be in 1..=4096" });
            }
        }
        if !(self.view_m.is_finite() && self.view_m > 0.0) {
            return Err(RenderError::Invalid {
                what: "view_m",
                value: self.view_m.to_string(),
                reason: "must be a finite width > 0",
            });
        }
        Ok(())
    }
}

/// World → pixel mapping centred on a point.
#[derive(Debug, Clone, Copy)]
struct View {
    cx: f64,
    cy: f64,
    px_per_m: f64,
    w: f64,
    h: f64,
}

impl View {
    #[inline]
    fn px(&self, x: f64, y: f64) -> (f32, f32) {
        (((x - self.cx) * self.px_per_m + 0.5 * self.w) as f32, (0.5 * self.h - (y - self.cy) * self.px_per_m) as f32)
    }

    /// Half the view's diagonal, m (what may be visible from the centre).
    fn radius_m(&self) -> f64 {
        0.5 * (self.w * self.w + self.h * self.h).sqrt() / self.px_per_m
    }
}

fn paint(r: u8, g: u8, b: u8) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color_rgba8(r, g, b, 255);
    p.anti_alias = true;
    p
}

fn stroke(width_px: f32, dash: Option<(f32, f32)>) -> Stroke {
    Stroke {
        width: width_px.max(0.5),
        line_cap: LineCap::Butt,
        line_join: LineJoin::Round,
        dash: dash.and_then(|(on, off)| StrokeDash::new(vec![on.max(0.5), off.max(0.5)], 0.0)),
        ..Stroke::default()
    }
}

/// Polylines of the road's points offset by `offset_m` that fall near the view, one per
/// visible run of samples (a road may pass through the view more than once).
fn road_polylines(road: &Road, view: &View, offset_m: f64) -> Vec<PathBuilder> {
    let reach = view.radius_m() + 0.5 * road.lane_width_m() + 5.0;
    let reach2 = reach * reach;
    let mut out = Vec::new();
    let mut pb: Option<PathBuilder> = None;
    for p in road.samples() {
        let d2 = (p.x_m - view.cx).powi(2) + (p.y_m - view.cy).powi(2);
        if d2 <= reach2 {
            let (x, y) = p.offset(offset_m);
            let (u, v) = view.px(x, y);
            match pb.as_mut() {
                Some(b) => b.line_to(u, v),
                None => {
                    let mut b = PathBuilder::new();
                    b.move_to(u, v);
                    pb = Some(b);
                }
            }
        } else if let Some(b) = pb.take() {
            out.push(b);
        }
    }
    out.extend(pb);
    out
}

/// A rectangle of `length` × `width` m centred at (x, y) along `heading`, as a path.
fn oriented_rect(view: &View, x: f64, y: f64, heading: f64, length: f64, width: f64) -> Option<tiny_skia::Path> {
    let (s, c) = heading.sin_cos();
    let (hl, hw) = (0.5 * length, 0.5 * width);
    let mut pb = PathBuilder::new();
    for (k, (a, b)) in [(hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)].into_iter().enumerate() {
        let (u, v) = view.px(x + a * c - b * s, y + a * s + b * c);
        if k == 0 { pb.move_to(u, v) } else { pb.line_to(u, v) }
    }
    pb.close();
    pb.finish()
}

/// Draws env's picture into an RGBA pixmap (`width_px` × `height_px`, opaque).
/// `path_m` holds the recent CG positions (x, y), oldest first.
pub fn render(
    road: &Road,
    vehicle: &VehicleSnapshot,
    path_m: &[(f64, f64)],
    opts: &RenderOptions,
) -> Result<Pixmap, RenderError> {
    opts.validate()?;
    let (w, h) = (opts.width_px, opts.height_px);
    let mut pm = Pixmap::new(w, h).ok_or(RenderError::Invalid {
        what: "size",
        value: format!("{w}x{h}"),
        reason: "cannot allocate",
    })?;
    let st = &vehicle.state;
    let finite = st.x_m.is_finite() && st.y_m.is_finite() && st.yaw_rad.is_finite();
    let (cx, cy) = if finite { (st.x_m, st.y_m) } else { (0.0, 0.0) };
    let view = View { cx, cy, px_per_m: f64::from(w) / opts.view_m, w: f64::from(w), h: f64::from(h) };
    let ppm = view.px_per_m as f32;
    let id = Transform::identity();

    // Grass.
    pm.fill(Color::from_rgba8(92, 140, 74, 255));

    let half = 0.5 * road.lane_width_m();
    // Road surface: the lane plus a shoulder of 1 m on each side.
    let surface_w = (road.lane_width_m() + 2.0) as f32 * ppm;
    for pb in road_polylines(road, &view, 0.0) {
        if let Some(p) = pb.finish() {
            pm.stroke_path(&p, &paint(70, 70, 76), &stroke(surface_w, None), id, None);
        }
    }
    // Lane edges (solid white) and the dashed centreline (yellow).
    for off in [half, -half] {
        for pb in road_polylines(road, &view, off) {
            if let Some(p) = pb.finish() {
                pm.stroke_path(&p, &paint(240, 240, 240), &stroke(0.15 * ppm, None), id, None);
            }
        }
    }
    for pb in road_polylines(road, &view, 0.0) {
        if let Some(p) = pb.finish() {
            pm.stroke_path(&p, &paint(230, 200, 60), &stroke(0.12 * ppm, Some((3.0 * ppm, 3.0 * ppm))), id, None);
        }
    }

    // Recent path of the CG.
    let mut pb = PathBuilder::new();
    let mut n = 0;
    for &(x, y) in path_m.iter().filter(|(x, y)| x.is_finite() && y.is_finite()) {
        let (u, v) = view.px(x, y);
        if n == 0 {
            pb.move_to(u, v)
        } else {
            pb.line_to(u, v)
        }
        n += 1;
    }
    if n >= 2
        && let Some(p) = pb.finish()
    {
        let mut s = stroke(0.25 * ppm, None);
        s.line_cap = LineCap::Round;
        pm.stroke_path(&p, &paint(40, 140, 255), &s, id, None);
    }

    if finite {
        draw_vehicle(&mut pm, &view, vehicle);
    }
    Ok(pm)
}

fn draw_vehicle(pm: &mut Pixmap, view: &View, snap: &VehicleSnapshot) {
    let v = &snap.vehicle;
    let st = &snap.state;
    let (s, c) = st.yaw_rad.sin_cos();
    let id = Transform::identity();
    let track = v.track_width_m;
    let (wheel_l, wheel_w) = (0.7, 0.25);
    let wheel_paint = paint(25, 25, 25);
    // Wheels first (the body covers their inner halves).
    let axles = [(v.lf_m, snap.steer_rad), (-v.lr_m, 0.0)];
    for (ax, steer) in axles {
        for side in [0.5 * track, -0.5 * track] {
            let (wx, wy) = (st.x_m + ax * c - side * s, st.y_m + ax * s + side * c);
            if let Some(p) = oriented_rect(view, wx, wy, st.yaw_rad + steer, wheel_l, wheel_w) {
                pm.fill_path(&p, &wheel_paint, FillRule::Winding, id, None);
            }
        }
    }
    // Body: from the rear overhang to the front overhang, track + 0.1 m wide, slightly
    // narrower than the wheels' outer edges so that the front wheels show.
    let front = v.lf_m + FRONT_OVERHANG_M;
    let rear = v.lr_m + REAR_OVERHANG_M;
    let length = front + rear;
    let mid = 0.5 * (front - rear);
    let (bx, by) = (st.x_m + mid * c, st.y_m + mid * s);
    let body_w = (track - 0.1).max(0.5);
    if let Some(p) = oriented_rect(view, bx, by, st.yaw_rad, length, body_w) {
        pm.fill_path(&p, &paint(210, 40, 40), FillRule::Winding, id, None);
        let ppm = view.px_per_m as f32;
        pm.stroke_path(&p, &paint(120, 15, 15), &stroke(0.08 * ppm, None), id, None);
    }
    // Windscreen: marks the front.
    let ws = v.lf_m - 0.2;
    let (wx, wy) = (st.x_m + ws * c, st.y_m + ws * s);
    if let Some(p) = oriented_rect(view, wx, wy, st.yaw_rad, 0.5, body_w - 0.3) {
        pm.fill_path(&p, &paint(150, 200, 235), FillRule::Winding, id, None);
    }
}

/// The pixmap's pixels as tightly packed RGB (the pixmap is opaque, so the premultiplied
/// RGBA is the colour): `height × width × 3` bytes, rows top to bottom.
pub fn to_rgb(pm: &Pixmap) -> Vec<u8> {
    let mut out = Vec::with_capacity(pm.width() as usize * pm.height() as usize * 3);
    for px in pm.data().chunks_exact(4) {
        out.extend_from_slice(&px[..3]);
    }
    out
}

/// Writes `rgb` (from [`to_rgb`]) into `out` (same length). For callers that own the buffer.
pub fn write_rgb(pm: &Pixmap, out: &mut [u8]) {
    for (o, px) in out.chunks_exact_mut(3).zip(pm.data().chunks_exact(4)) {
        o.copy_from_slice(&px[..3]);
    }
}
