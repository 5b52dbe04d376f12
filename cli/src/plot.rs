//! The paper's Fig. 9 as a PNG, with no plotting library: reward and steps per training
//! episode, the mean over a moving window of 20 episodes and its 90% confidence bounds
//! (mean ± 1.645·σ/√n, the normal approximation), rasterised here and written as an
//! uncompressed PNG (zlib stored blocks; PNG spec, RFC 1950/1951).

use std::path::Path;

const W: usize = 900;
const H: usize = 640;
type Rgb = [u8; 3];
const WHITE: Rgb = [255, 255, 255];
const BLACK: Rgb = [0, 0, 0];
const GREY: Rgb = [200, 200, 200];
/// Mean line and band colours of the two panels.
const LINES: [Rgb; 2] = [[31, 119, 180], [214, 39, 40]];
const BANDS: [Rgb; 2] = [[174, 199, 232], [255, 187, 187]];

/// A 5×7 font for what the figure writes; other characters draw as blanks.
fn glyph(c: char) -> [u8; 7] {
    match c {
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        '-' => [0, 0, 0, 0x1F, 0, 0, 0],
        '.' => [0, 0, 0, 0, 0, 0x0C, 0x0C],
        '%' => [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03],
        '/' => [0, 0x01, 0x02, 0x04, 0x08, 0x10, 0],
        ':' => [0, 0x0C, 0x0C, 0, 0x0C, 0x0C, 0],
        '=' => [0, 0, 0x1F, 0, 0x1F, 0, 0],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        'a' => [0, 0, 0x0E, 0x01, 0x0F, 0x11, 0x0F],
        'b' => [0x10, 0x10, 0x16, 0x19, 0x11, 0x11, 0x1E],
        'c' => [0, 0, 0x0E, 0x10, 0x10, 0x11, 0x0E],
        'd' => [0x01, 0x01, 0x0D, 0x13, 0x11, 0x11, 0x0F],
        'e' => [0, 0, 0x0E, 0x11, 0x1F, 0x10, 0x0E],
        'f' => [0x06, 0x09, 0x08, 0x1C, 0x08, 0x08, 0x08],
        'g' => [0, 0, 0x0F, 0x11, 0x0F, 0x01, 0x0E],
        'h' => [0x10, 0x10, 0x16, 0x19, 0x11, 0x11, 0x11],
        'i' => [0x04, 0, 0x0C, 0x04, 0x04, 0x04, 0x0E],
        'k' => [0x10, 0x10, 0x12, 0x14, 0x18, 0x14, 0x12],
        'l' => [0x0C, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'm' => [0, 0, 0x1A, 0x15, 0x15, 0x11, 0x11],
        'n' => [0, 0, 0x16, 0x19, 0x11, 0x11, 0x11],
        'o' => [0, 0, 0x0E, 0x11, 0x11, 0x11, 0x0E],
        'p' => [0, 0, 0x1E, 0x11, 0x1E, 0x10, 0x10],
        'r' => [0, 0, 0x16, 0x19, 0x10, 0x10, 0x10],
        's' => [0, 0, 0x0E, 0x10, 0x0E, 0x01, 0x1E],
        't' => [0x08, 0x08, 0x1C, 0x08, 0x08, 0x09, 0x06],
        'u' => [0, 0, 0x11, 0x11, 0x11, 0x13, 0x0D],
        'v' => [0, 0, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'w' => [0, 0, 0x11, 0x11, 0x15, 0x15, 0x0A],
        'x' => [0, 0, 0x11, 0x0A, 0x04, 0x0A, 0x11],
        'y' => [0, 0, 0x11, 0x11, 0x0F, 0x01, 0x0E],
        _ => [0; 7],
    }
}

struct Canvas {
    px: Vec<Rgb>,
}

impl Canvas {
    fn set(&mut self, x: i64, y: i64, c: Rgb) {
        if (0..W as i64).contains(&x) && (0..H as i64).contains(&y) {
            self.px[y as usize * W + x as usize] = c;
        }
    }

    fn line(&mut self, (x0, y0): (i64, i64), (x1, y1): (i64, i64), c: Rgb) {
        // Bresenham, two pixels thick.
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let (mut x, mut y, mut err) = (x0, y0, dx + dy);
        loop {
            self.set(x, y, c);
            self.set(x, y + 1, c);
            if x == x1 && y == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }

    fn text(&mut self, x: i64, y: i64, s: &str, scale: i64) {
        for (i, ch) in s.chars().enumerate() {
            let g = glyph(ch);
            for (row, bits) in g.iter().enumerate() {
                for col in 0..5 {
                    if bits & (0x10 >> col) != 0 {
                        for a in 0..scale {
                            for b in 0..scale {
                                self.set(
                                    x + (i as i64 * 6 + col) * scale + a,
                                    y + row as i64 * scale + b,
                                    BLACK,
                                );
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Moving-window mean and 90% confidence bounds of the mean.
pub fn window_stats(values: &[f64], window: usize) -> Vec<(f64, f64, f64)> {
    (0..values.len())
        .map(|i| {
            let w = &values[(i + 1).saturating_sub(window)..=i];
            let n = w.len() as f64;
            let mean = w.iter().sum::<f64>() / n;
            let var = if w.len() > 1 {
                w.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)
            } else {
                0.0
            };
            let half = 1.645 * (var / n).sqrt();
            (mean, mean - half, mean + half)
        })
        .collect()
}

fn label(v: f64) -> String {
    if v.abs() >= 10.0 || v == v.round() {
        format!("{v:.0}")
    } else {
        format!("{v:.1}")
    }
}

fn panel(c: &mut Canvas, top: i64, height: i64, name: &str, values: &[f64], k: usize) {
    let (left, right) = (90i64, W as i64 - 30);
    let stats = window_stats(values, 20);
    let (mut lo, mut hi) = stats
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), s| {
            (a.min(s.1), b.max(s.2))
        });
    if !lo.is_finite() || !hi.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        (lo, hi) = (lo - 0.5, hi + 0.5);
    }
    let n = values.len().max(2);
    let x_of = |i: usize| left + ((right - left) as f64 * i as f64 / (n - 1) as f64) as i64;
    let y_of = |v: f64| top + height - ((height as f64) * (v - lo) / (hi - lo)) as i64;
    for (i, s) in stats.iter().enumerate() {
        let x = x_of(i);
        let next = if i + 1 < stats.len() {
            x_of(i + 1)
        } else {
            x + 1
        };
        for xx in x..next.max(x + 1) {
            for y in y_of(s.2)..=y_of(s.1) {
                c.set(xx, y, BANDS[k]);
            }
        }
    }
    for i in 1..stats.len() {
        c.line(
            (x_of(i - 1), y_of(stats[i - 1].0)),
            (x_of(i), y_of(stats[i].0)),
            LINES[k],
        );
    }
    // Frame, ticks and labels.
    c.line((left, top), (right, top), BLACK);
    c.line((left, top + height), (right, top + height), BLACK);
    c.line((left, top), (left, top + height), BLACK);
    c.line((right, top), (right, top + height), BLACK);
    for t in 0..=4 {
        let v = lo + (hi - lo) * t as f64 / 4.0;
        let y = y_of(v);
        c.line((left - 6, y), (left, y), BLACK);
        for x in (left + 1..right).step_by(6) {
            c.set(x, y, GREY);
        }
        c.text(left - 12 - 12 * label(v).len() as i64, y - 7, &label(v), 2);
        let e = ((values.len().max(1) - 1) as f64 * t as f64 / 4.0).round() as usize;
        let x = x_of(e);
        c.line((x, top + height), (x, top + height + 6), BLACK);
        c.text(
            x - 6 * label(e as f64 + 1.0).len() as i64,
            top + height + 10,
            &label(e as f64 + 1.0),
            2,
        );
    }
    c.text(left + 10, top + 8, name, 2);
}

/// Writes Fig. 9 for one stage: reward (top) and steps (bottom) per training episode.
pub fn fig9(path: &Path, stage: &str, rewards: &[f64], steps: &[f64]) -> std::io::Result<()> {
    let mut c = Canvas {
        px: vec![WHITE; W * H],
    };
    c.text(
        90,
        12,
        &format!("{stage}: mean and 90% bounds over 20 episodes"),
        2,
    );
    panel(&mut c, 50, 230, "reward", rewards, 0);
    panel(&mut c, 340, 230, "steps", steps, 1);
    c.text(W as i64 / 2 - 40, H as i64 - 24, "episode", 2);
    std::fs::write(path, encode_png(&c.px, W, H))
}

/// The IEEE CRC-32 of PNG chunks (reflected polynomial 0xEDB88320).
fn crc32(bytes: &[u8]) -> u32 {
    crate::tb::crc32_reflected(0xEDB8_8320, bytes)
}

fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    out.extend_from_slice(&(data.len() as u32).to_be_bytes());
    let mut body = kind.to_vec();
    body.extend_from_slice(data);
    out.extend_from_slice(&body);
    out.extend_from_slice(&crc32(&body).to_be_bytes());
}

/// An 8-bit RGB PNG with stored (uncompressed) deflate blocks.
pub fn encode_png(px: &[Rgb], w: usize, h: usize) -> Vec<u8> {
    let mut raw = Vec::with_capacity(h * (1 + 3 * w));
    for row in px.chunks(w) {
        raw.push(0); // filter: none
        for p in row {
            raw.extend_from_slice(p);
        }
    }
    let mut z = vec![0x78, 0x01];
    let blocks: Vec<&[u8]> = raw.chunks(65_535).collect();
    for (i, b) in blocks.iter().enumerate() {
        z.push((i + 1 == blocks.len()) as u8);
        z.extend_from_slice(&(b.len() as u16).to_le_bytes());
        z.extend_from_slice(&(!(b.len() as u16)).to_le_bytes());
        z.extend_from_slice(b);
    }
    let (mut a, mut b) = (1u32, 0u32);
    for &x in &raw {
        a = (a + x as u32) % 65_521;
        b = (b + a) % 65_521;
    }
    z.extend_from_slice(&((b << 16) | a).to_be_bytes());
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&(w as u32).to_be_bytes());
    ihdr.extend_from_slice(&(h as u32).to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
    chunk(&mut out, b"IHDR", &ihdr);
    chunk(&mut out, b"IDAT", &z);
    chunk(&mut out, b"IEND", &[]);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_bounds_hold_the_mean() {
        let v: Vec<f64> = (0..50).map(|i| (i % 7) as f64).collect();
        for (m, lo, hi) in window_stats(&v, 20) {
            assert!(lo <= m && m <= hi);
        }
        let s = window_stats(&[1.0, 3.0], 20);
        assert_eq!(s[1].0, 2.0);
        // σ = √2, n = 2: half-width 1.645·√2/√2.
        assert!((s[1].2 - 2.0 - 1.645).abs() < 1e-12);
    }

    #[test]
    fn png_is_well_formed_and_holds_the_pixels() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        let dir = std::env::temp_dir().join(format!("tenon-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("fig.png");
        let rewards: Vec<f64> = (0..120).map(|i| (i as f64 / 120.0).min(0.8)).collect();
        let steps: Vec<f64> = (0..120).map(|i| 100.0 - i as f64 * 0.5).collect();
        fig9(&path, "search-1mm", &rewards, &steps).expect("write");
        let b = std::fs::read(&path).expect("read");
        assert_eq!(&b[..8], b"\x89PNG\r\n\x1a\n");
        assert_eq!(&b[12..16], b"IHDR");
        assert_eq!(
            u32::from_be_bytes(b[16..20].try_into().expect("4")),
            W as u32
        );
        assert_eq!(
            u32::from_be_bytes(b[20..24].try_into().expect("4")),
            H as u32
        );
        // Walk the chunks, checking every CRC; unpack the stored blocks.
        let mut at = 8;
        let mut idat = Vec::new();
        while at < b.len() {
            let len = u32::from_be_bytes(b[at..at + 4].try_into().expect("4")) as usize;
            let body = &b[at + 4..at + 8 + len];
            let crc = u32::from_be_bytes(b[at + 8 + len..at + 12 + len].try_into().expect("4"));
            assert_eq!(crc, crc32(body));
            if &body[..4] == b"IDAT" {
                idat.extend_from_slice(&body[4..]);
            }
            at += 12 + len;
        }
        let mut raw = Vec::new();
        let mut p = 2;
        loop {
            let last = idat[p] & 1 == 1;
            let n = u16::from_le_bytes([idat[p + 1], idat[p + 2]]) as usize;
            raw.extend_from_slice(&idat[p + 5..p + 5 + n]);
            p += 5 + n;
            if last {
                break;
            }
        }
        assert_eq!(raw.len(), H * (1 + 3 * W));
        let has = |c: Rgb| {
            raw.chunks(1 + 3 * W)
                .any(|row| row[1..].chunks(3).any(|px| px == c))
        };
        assert!(has(LINES[0]) && has(LINES[1]), "mean lines missing");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
