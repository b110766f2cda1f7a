//! `map.png` and `map.svg`: the layout of `crate::map::picture::Picture` drawn — the PNG with
//! embedded-graphics (lines, circles, the built-in bitmap fonts: no font file needed) into an
//! RGB buffer encoded by the png crate; the SVG with the map layer as an embedded PNG (a
//! million points as vector dots would not open) under vector trajectory, targets, scale bar,
//! north arrow and legend.

use crate::map::picture::{Picture, height_colour};
use anyhow::{Context, Result};
use base64::Engine;
use embedded_graphics::mono_font::MonoTextStyleBuilder;
use embedded_graphics::mono_font::ascii::{FONT_9X15_BOLD, FONT_10X20};
use embedded_graphics::pixelcolor::Rgb888;
use embedded_graphics::prelude::*;
use embedded_graphics::primitives::{Circle, Line, Polyline, PrimitiveStyle, Rectangle, Triangle};
use embedded_graphics::text::{Alignment, Baseline, Text, TextStyleBuilder};
use std::convert::Infallible;
use std::io::Write;
use std::path::{Path, PathBuf};

const TRAJECTORY: Rgb888 = Rgb888::new(214, 39, 40);
const TARGET: Rgb888 = Rgb888::new(255, 127, 14);
const INK: Rgb888 = Rgb888::BLACK;
const LEGEND_W: f64 = 200.0;

/// An RGB raster that embedded-graphics draws into.
struct Canvas {
    w: u32,
    h: u32,
    rgb: Vec<u8>,
}

impl OriginDimensions for Canvas {
    fn size(&self) -> Size {
        Size::new(self.w, self.h)
    }
}

impl DrawTarget for Canvas {
    type Color = Rgb888;
    type Error = Infallible;
    fn draw_iter<I: IntoIterator<Item = Pixel<Rgb888>>>(
        &mut self,
        pixels: I,
    ) -> Result<(), Infallible> {
        for Pixel(p, c) in pixels {
            if p.x >= 0 && p.y >= 0 && (p.x as u32) < self.w && (p.y as u32) < self.h {
                let i = (p.y as usize * self.w as usize + p.x as usize) * 3;
                self.rgb[i..i + 3].copy_from_slice(&[c.r(), c.g(), c.b()]);
            }
        }
        Ok(())
    }
}

fn pt((x, y): (f64, f64)) -> Point {
    Point::new(x.round() as i32, y.round() as i32)
}

/// Metres as a label: "50 m", "2 km", "0.5 m".
pub fn length_label(m: f64) -> String {
    if m >= 1000.0 {
        format!("{} km", m / 1000.0)
    } else {
        format!("{m} m")
    }
}

/// A height to 0.1 m, without a "-0.0".
fn height_label(z: f64) -> String {
    let s = format!("{z:.1}");
    if s == "-0.0" { "0.0".into() } else { s }
}

fn encode_png(w: u32, h: u32, data: &[u8], colour: png::ColorType) -> Result<Vec<u8>> {
    let mut bytes = Vec::new();
    let mut enc = png::Encoder::new(&mut bytes, w, h);
    enc.set_color(colour);
    enc.set_depth(png::BitDepth::Eight);
    let mut wr = enc.write_header().context("PNG header")?;
    wr.write_image_data(data).context("PNG data")?;
    wr.finish().context("PNG end")?;
    Ok(bytes)
}

pub fn write_png(path: &Path, pic: &Picture) -> Result<PathBuf> {
    let (w, h) = (pic.width, pic.height);
    let mut c = Canvas {
        w,
        h,
        rgb: vec![255; w as usize * h as usize * 3],
    };
    for (i, px) in pic.map_rgb.iter().enumerate() {
        if let Some(rgb) = px {
            c.rgb[i * 3..i * 3 + 3].copy_from_slice(rgb);
        }
    }
    let text = |s: &str, at: (f64, f64), align: Alignment, c: &mut Canvas| {
        let style = MonoTextStyleBuilder::new()
            .font(&FONT_9X15_BOLD)
            .text_color(INK)
            .background_color(Rgb888::WHITE)
            .build();
        let ts = TextStyleBuilder::new()
            .alignment(align)
            .baseline(Baseline::Middle)
            .build();
        let _ = Text::with_text_style(s, pt(at), style, ts).draw(c);
    };
    let line: Vec<Point> = pic.trajectory.iter().map(|&p| pt(p)).collect();
    let _ = Polyline::new(&line)
        .into_styled(PrimitiveStyle::with_stroke(TRAJECTORY, 2))
        .draw(&mut c);
    for &(p, id, surveyed) in &pic.targets {
        let style = if surveyed {
            PrimitiveStyle::with_stroke(INK, 3)
        } else {
            PrimitiveStyle::with_fill(TARGET)
        };
        let _ = Circle::with_center(pt(p), 14)
            .into_styled(style)
            .draw(&mut c);
        text(
            &format!("T{id}"),
            (p.0 + 11.0, p.1 - 11.0),
            Alignment::Left,
            &mut c,
        );
    }
    // Scale bar: a black bar with end ticks, its length above.
    let ((x0, y0), len, metres) = pic.scale_bar;
    let _ = Rectangle::new(pt((x0, y0 - 3.0)), Size::new(len.round() as u32, 6))
        .into_styled(PrimitiveStyle::with_fill(INK))
        .draw(&mut c);
    for x in [x0, x0 + len] {
        let _ = Line::new(pt((x, y0 - 9.0)), pt((x, y0 + 9.0)))
            .into_styled(PrimitiveStyle::with_stroke(INK, 2))
            .draw(&mut c);
    }
    text(
        &length_label(metres),
        (x0 + len / 2.0, y0 - 18.0),
        Alignment::Center,
        &mut c,
    );
    // North arrow: G's +y is north at the origin.
    let ((ax, ay), alen) = pic.north_arrow;
    let _ = Triangle::new(
        pt((ax, ay)),
        pt((ax - 9.0, ay + alen)),
        pt((ax + 9.0, ay + alen)),
    )
    .into_styled(PrimitiveStyle::with_fill(INK))
    .draw(&mut c);
    let n_style = MonoTextStyleBuilder::new()
        .font(&FONT_10X20)
        .text_color(INK)
        .background_color(Rgb888::WHITE)
        .build();
    let _ = Text::with_text_style(
        "N",
        pt((ax, ay + alen + 14.0)),
        n_style,
        TextStyleBuilder::new()
            .alignment(Alignment::Center)
            .baseline(Baseline::Middle)
            .build(),
    )
    .draw(&mut c);
    // Height legend, bottom right.
    let (lx, ly) = (f64::from(w) - 40.0 - LEGEND_W, y0 - 6.0);
    for k in 0..LEGEND_W as u32 {
        let col = height_colour(f64::from(k) / (LEGEND_W - 1.0));
        let _ = Line::new(
            pt((lx + f64::from(k), ly)),
            pt((lx + f64::from(k), ly + 12.0)),
        )
        .into_styled(PrimitiveStyle::with_stroke(
            Rgb888::new(col[0], col[1], col[2]),
            1,
        ))
        .draw(&mut c);
    }
    let (z0, z1) = (
        height_label(pic.height_range.0),
        height_label(pic.height_range.1),
    );
    text(&z0, (lx, ly + 24.0), Alignment::Left, &mut c);
    text(
        &format!("{z1} m up"),
        (lx + LEGEND_W, ly + 24.0),
        Alignment::Right,
        &mut c,
    );
    text(
        "height in G",
        (lx + LEGEND_W / 2.0, ly - 10.0),
        Alignment::Center,
        &mut c,
    );
    let bytes = encode_png(w, h, &c.rgb, png::ColorType::Rgb)?;
    std::fs::write(path, bytes).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path.to_path_buf())
}

pub fn write_svg(path: &Path, pic: &Picture) -> Result<PathBuf> {
    let (w, h) = (pic.width, pic.height);
    let mut rgba = vec![0u8; w as usize * h as usize * 4];
    for (i, px) in pic.map_rgb.iter().enumerate() {
        if let Some([r, g, b]) = px {
            rgba[i * 4..i * 4 + 4].copy_from_slice(&[*r, *g, *b, 255]);
        }
    }
    let layer = base64::engine::general_purpose::STANDARD.encode(encode_png(
        w,
        h,
        &rgba,
        png::ColorType::Rgba,
    )?);
    let mut s = String::new();
    use std::fmt::Write as _;
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="14" font-weight="bold">"#
    );
    let _ = writeln!(s, r#"<rect width="{w}" height="{h}" fill="white"/>"#);
    let _ = writeln!(
        s,
        r#"<image x="0" y="0" width="{w}" height="{h}" style="image-rendering:pixelated" href="data:image/png;base64,{layer}"/>"#
    );
    let pts: Vec<String> = pic
        .trajectory
        .iter()
        .map(|(x, y)| format!("{x:.1},{y:.1}"))
        .collect();
    let _ = writeln!(
        s,
        r#"<polyline fill="none" stroke="rgb(214,39,40)" stroke-width="2" points="{}"/>"#,
        pts.join(" ")
    );
    for &((x, y), id, surveyed) in &pic.targets {
        let style = if surveyed {
            r#"fill="none" stroke="black" stroke-width="3""#
        } else {
            r#"fill="rgb(255,127,14)""#
        };
        let _ = writeln!(
            s,
            r#"<circle cx="{x:.1}" cy="{y:.1}" r="7" {style}/><text x="{:.1}" y="{:.1}" dominant-baseline="middle" stroke="white" stroke-width="3" paint-order="stroke">T{id}</text>"#,
            x + 11.0,
            y - 11.0
        );
    }
    let ((x0, y0), len, metres) = pic.scale_bar;
    let _ = writeln!(
        s,
        r#"<rect x="{x0:.1}" y="{:.1}" width="{len:.1}" height="6"/><line x1="{x0:.1}" y1="{:.1}" x2="{x0:.1}" y2="{:.1}" stroke="black" stroke-width="2"/><line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="black" stroke-width="2"/><text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
        y0 - 3.0,
        y0 - 9.0,
        y0 + 9.0,
        x0 + len,
        y0 - 9.0,
        x0 + len,
        y0 + 9.0,
        x0 + len / 2.0,
        y0 - 14.0,
        length_label(metres)
    );
    let ((ax, ay), alen) = pic.north_arrow;
    let _ = writeln!(
        s,
        r#"<polygon points="{ax:.1},{ay:.1} {:.1},{:.1} {:.1},{:.1}"/><text x="{ax:.1}" y="{:.1}" text-anchor="middle" font-size="20">N</text>"#,
        ax - 9.0,
        ay + alen,
        ax + 9.0,
        ay + alen,
        ay + alen + 20.0
    );
    let (lx, ly) = (f64::from(w) - 40.0 - LEGEND_W, y0 - 6.0);
    let _ = writeln!(
        s,
        r#"<defs><linearGradient id="height">{}</linearGradient></defs><rect x="{lx:.1}" y="{ly:.1}" width="{LEGEND_W}" height="12" fill="url(#height)"/>"#,
        (0..=10)
            .map(|k| {
                let c = height_colour(f64::from(k) / 10.0);
                format!(
                    r#"<stop offset="{}" stop-color="rgb({},{},{})"/>"#,
                    f64::from(k) / 10.0,
                    c[0],
                    c[1],
                    c[2]
                )
            })
            .collect::<String>()
    );
    let (z0, z1) = (
        height_label(pic.height_range.0),
        height_label(pic.height_range.1),
    );
    let _ = writeln!(
        s,
        r#"<text x="{lx:.1}" y="{:.1}">{z0}</text><text x="{:.1}" y="{:.1}" text-anchor="end">{z1} m up</text><text x="{:.1}" y="{:.1}" text-anchor="middle">height in G</text>"#,
        ly + 28.0,
        lx + LEGEND_W,
        ly + 28.0,
        lx + LEGEND_W / 2.0,
        ly - 6.0
    );
    s.push_str("</svg>\n");
    let mut out = super::create(path)?;
    out.write_all(s.as_bytes())
        .and_then(|()| out.flush())
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path.to_path_buf())
}
