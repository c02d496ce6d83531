//! COLMAP sparse models: `cameras`, `images` and `points3D` in the text (`.txt`) and binary (`.bin`)
//! formats of COLMAP's `src/colmap/scene/reconstruction_io.cc` (little-endian binary).
//!
//! Conversion at the edge (docs/CONVENTIONS.md): COLMAP puts the centre of pixel (0, 0) at
//! (0.5, 0.5); this crate at (0, 0). Principal points of [`ColmapCamera::to_camera`] and the 2D
//! points of [`ColmapImage::points2d`] are therefore in our convention (COLMAP's minus 0.5), and the
//! writers add the 0.5 back. Camera parameters in [`ColmapCamera::params`] stay exactly as in the
//! file. Image poses are camera-from-world (`x_cam = R(q) x_world + t`), as in the file.

use super::TextFileError;
use crate::geometry::camera::Camera;
use crate::geometry::pose::CamFromWorld;
use crate::geometry::quaternion::Quat;
use crate::util::atomic::{write_atomic, write_atomic_with};
use nalgebra::{Vector2, Vector3};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Errors of the COLMAP reader and writer, naming the file (and line for text files).
#[derive(Debug, thiserror::Error)]
pub enum ColmapError {
    #[error(transparent)]
    File(#[from] TextFileError),
    #[error("{path}: truncated or corrupt binary file at byte {offset}: {why}")]
    Binary {
        path: PathBuf,
        offset: usize,
        why: String,
    },
    #[error("{dir}: no cameras/images/points3D .bin or .txt model")]
    NoModel { dir: PathBuf },
    #[error("camera {id}: {why}")]
    Camera { id: u32, why: String },
}

/// COLMAP's camera models: (id, name, number of parameters).
pub const CAMERA_MODELS: [(i32, &str, usize); 11] = [
    (0, "SIMPLE_PINHOLE", 3),
    (1, "PINHOLE", 4),
    (2, "SIMPLE_RADIAL", 4),
    (3, "RADIAL", 5),
    (4, "OPENCV", 8),
    (5, "OPENCV_FISHEYE", 8),
    (6, "FULL_OPENCV", 12),
    (7, "FOV", 5),
    (8, "SIMPLE_RADIAL_FISHEYE", 4),
    (9, "RADIAL_FISHEYE", 5),
    (10, "THIN_PRISM_FISHEYE", 12),
];

fn model_by_name(name: &str) -> Option<(i32, &'static str, usize)> {
    CAMERA_MODELS.iter().copied().find(|m| m.1 == name)
}

fn model_by_id(id: i32) -> Option<(i32, &'static str, usize)> {
    CAMERA_MODELS.iter().copied().find(|m| m.0 == id)
}

/// A camera as stored by COLMAP.
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapCamera {
    pub id: u32,
    /// Model name, e.g. `SIMPLE_RADIAL`.
    pub model: String,
    pub width: u64,
    pub height: u64,
    /// Parameters as in the file (principal point in COLMAP's 0.5 convention).
    pub params: Vec<f64>,
}

impl ColmapCamera {
    /// This crate's camera (SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL; principal point minus 0.5).
    pub fn to_camera(&self) -> Result<Camera, ColmapError> {
        let err = |why: String| ColmapError::Camera { id: self.id, why };
        let p = &self.params;
        let (w, h) = (self.width as usize, self.height as usize);
        let cam = match self.model.as_str() {
            "SIMPLE_PINHOLE" => Camera::pinhole(w, h, p[0], p[0], p[1] - 0.5, p[2] - 0.5),
            "PINHOLE" => Camera::pinhole(w, h, p[0], p[1], p[2] - 0.5, p[3] - 0.5),
            "SIMPLE_RADIAL" => Camera::simple_radial(w, h, p[0], p[1] - 0.5, p[2] - 0.5, p[3]),
            other => return Err(err(format!("model {other} is not supported"))),
        };
        cam.map_err(|e| err(e.to_string()))
    }
}

/// A registered image.
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapImage {
    pub id: u32,
    /// Camera-from-world pose.
    pub pose: CamFromWorld<f64>,
    /// The quaternion (w, x, y, z) as stored (kept to write the file back unchanged).
    pub qvec: [f64; 4],
    pub camera_id: u32,
    pub name: String,
    /// Keypoints in this crate's pixel convention (COLMAP's minus 0.5) and their 3D point, if any.
    pub points2d: Vec<(Vector2<f64>, Option<u64>)>,
}

/// A triangulated point.
#[derive(Clone, Debug, PartialEq)]
pub struct ColmapPoint3D {
    pub id: u64,
    pub xyz: Vector3<f64>,
    pub rgb: [u8; 3],
    pub error: f64,
    /// (image id, index into that image's points2d).
    pub track: Vec<(u32, u32)>,
}

/// A sparse model.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ColmapModel {
    pub cameras: BTreeMap<u32, ColmapCamera>,
    pub images: BTreeMap<u32, ColmapImage>,
    pub points3d: BTreeMap<u64, ColmapPoint3D>,
}

/// A 2D point of an image as the files store it, `X Y POINT3D_ID` (COLMAP's pixel convention,
/// -1 for no 3D point), in this crate's: the pixel centre at (0, 0), COLMAP's minus 0.5.
fn point2d_from_file(x: f64, y: f64, point3d_id: i64) -> (Vector2<f64>, Option<u64>) {
    (
        Vector2::new(x - 0.5, y - 0.5),
        (point3d_id >= 0).then_some(point3d_id as u64),
    )
}

/// [`point2d_from_file`] inverted: `(X, Y, POINT3D_ID)` as the files store them.
fn point2d_to_file(&(xy, point3d_id): &(Vector2<f64>, Option<u64>)) -> (f64, f64, i64) {
    (
        xy.x + 0.5,
        xy.y + 0.5,
        point3d_id.map(|p| p as i64).unwrap_or(-1),
    )
}

fn pose_from(qvec: [f64; 4], t: [f64; 3]) -> Result<CamFromWorld<f64>, String> {
    let q = Quat::new(qvec[0], qvec[1], qvec[2], qvec[3]);
    q.check_unit(1e-4).map_err(|e| e.to_string())?;
    let q = q.normalized().map_err(|e| e.to_string())?;
    Ok(CamFromWorld::from_quat(&q, Vector3::from(t)))
}

// ---------------------------------------------------------------- text

fn data_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
}

/// Line `line` of the text file `path` does not parse: `why`.
fn parse_error(path: &Path, line: usize, why: String) -> ColmapError {
    TextFileError::Parse {
        path: path.to_path_buf(),
        line,
        why,
    }
    .into()
}

fn parse_field<T: std::str::FromStr>(
    s: Option<&str>,
    what: &str,
    path: &Path,
    line: usize,
) -> Result<T, ColmapError> {
    let s = s.ok_or_else(|| parse_error(path, line, format!("missing {what}")))?;
    s.parse()
        .map_err(|_| parse_error(path, line, format!("{what} '{s}' is not valid")))
}

fn read_text_file(path: &Path) -> Result<String, ColmapError> {
    let text = std::fs::read_to_string(path).map_err(|cause| TextFileError::Io {
        path: path.to_path_buf(),
        cause,
    })?;
    Ok(text)
}

/// Parses `cameras.txt`.
pub fn parse_cameras_txt(
    text: &str,
    path: &Path,
) -> Result<BTreeMap<u32, ColmapCamera>, ColmapError> {
    let mut out = BTreeMap::new();
    for (line, l) in data_lines(text) {
        let mut f = l.split_whitespace();
        let id: u32 = parse_field(f.next(), "CAMERA_ID", path, line)?;
        let model: String = parse_field(f.next(), "MODEL", path, line)?;
        let (_, _, np) = model_by_name(&model)
            .ok_or_else(|| parse_error(path, line, format!("unknown camera model '{model}'")))?;
        let width = parse_field(f.next(), "WIDTH", path, line)?;
        let height = parse_field(f.next(), "HEIGHT", path, line)?;
        let params: Vec<f64> = f
            .map(|s| parse_field(Some(s), "PARAM", path, line))
            .collect::<Result<_, _>>()?;
        if params.len() != np {
            let why = format!("{model} takes {np} parameters, found {}", params.len());
            return Err(parse_error(path, line, why));
        }
        out.insert(
            id,
            ColmapCamera {
                id,
                model,
                width,
                height,
                params,
            },
        );
    }
    Ok(out)
}

/// Parses `images.txt` (two lines per image; the second holds `X Y POINT3D_ID` triples).
pub fn parse_images_txt(
    text: &str,
    path: &Path,
) -> Result<BTreeMap<u32, ColmapImage>, ColmapError> {
    let mut out = BTreeMap::new();
    // the points line may be empty, so walk raw lines after skipping the header comments
    let lines: Vec<&str> = text.lines().collect();
    let mut i = 0;
    while i < lines.len() {
        let l = lines[i].trim();
        let line = i + 1;
        i += 1;
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let mut f = l.split_whitespace();
        let id: u32 = parse_field(f.next(), "IMAGE_ID", path, line)?;
        let mut v = [0.0f64; 7];
        for (k, name) in ["QW", "QX", "QY", "QZ", "TX", "TY", "TZ"]
            .iter()
            .enumerate()
        {
            v[k] = parse_field(f.next(), name, path, line)?;
        }
        let camera_id: u32 = parse_field(f.next(), "CAMERA_ID", path, line)?;
        let name: String = parse_field(f.next(), "NAME", path, line)?;
        let qvec = [v[0], v[1], v[2], v[3]];
        let pose =
            pose_from(qvec, [v[4], v[5], v[6]]).map_err(|why| parse_error(path, line, why))?;
        let pts_line = lines.get(i).copied().unwrap_or("");
        i += 1;
        let toks: Vec<&str> = pts_line.split_whitespace().collect();
        if !toks.len().is_multiple_of(3) {
            let why = format!(
                "expected X Y POINT3D_ID triples, found {} values",
                toks.len()
            );
            return Err(parse_error(path, line + 1, why));
        }
        let mut points2d = Vec::with_capacity(toks.len() / 3);
        for c in toks.chunks(3) {
            let x: f64 = parse_field(Some(c[0]), "X", path, line + 1)?;
            let y: f64 = parse_field(Some(c[1]), "Y", path, line + 1)?;
            let pid: i64 = parse_field(Some(c[2]), "POINT3D_ID", path, line + 1)?;
            points2d.push(point2d_from_file(x, y, pid));
        }
        out.insert(
            id,
            ColmapImage {
                id,
                pose,
                qvec,
                camera_id,
                name,
                points2d,
            },
        );
    }
    Ok(out)
}

/// Parses `points3D.txt`.
pub fn parse_points3d_txt(
    text: &str,
    path: &Path,
) -> Result<BTreeMap<u64, ColmapPoint3D>, ColmapError> {
    let mut out = BTreeMap::new();
    for (line, l) in data_lines(text) {
        let mut f = l.split_whitespace();
        let id: u64 = parse_field(f.next(), "POINT3D_ID", path, line)?;
        let mut xyz = Vector3::zeros();
        for k in 0..3 {
            xyz[k] = parse_field(f.next(), "XYZ", path, line)?;
        }
        let mut rgb = [0u8; 3];
        for c in rgb.iter_mut() {
            *c = parse_field(f.next(), "RGB", path, line)?;
        }
        let error = parse_field(f.next(), "ERROR", path, line)?;
        let rest: Vec<&str> = f.collect();
        if !rest.len().is_multiple_of(2) {
            let why = "track must be IMAGE_ID POINT2D_IDX pairs";
            return Err(parse_error(path, line, why.into()));
        }
        let track = rest
            .chunks(2)
            .map(|c| {
                Ok((
                    parse_field(Some(c[0]), "IMAGE_ID", path, line)?,
                    parse_field(Some(c[1]), "POINT2D_IDX", path, line)?,
                ))
            })
            .collect::<Result<_, ColmapError>>()?;
        out.insert(
            id,
            ColmapPoint3D {
                id,
                xyz,
                rgb,
                error,
                track,
            },
        );
    }
    Ok(out)
}

/// Reads a text model (`cameras.txt`, `images.txt`, `points3D.txt`) from `dir`.
pub fn read_text_model(dir: &Path) -> Result<ColmapModel, ColmapError> {
    let (c, i, p) = (
        dir.join("cameras.txt"),
        dir.join("images.txt"),
        dir.join("points3D.txt"),
    );
    Ok(ColmapModel {
        cameras: parse_cameras_txt(&read_text_file(&c)?, &c)?,
        images: parse_images_txt(&read_text_file(&i)?, &i)?,
        points3d: parse_points3d_txt(&read_text_file(&p)?, &p)?,
    })
}

/// Writes a text model to `dir` (shortest round-trip decimals; each file atomically).
pub fn write_text_model(dir: &Path, m: &ColmapModel) -> Result<(), ColmapError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |cause| ColmapError::from(TextFileError::Io { path, cause })
    };
    let p = dir.join("cameras.txt");
    write_atomic_with(&p, |w| {
        writeln!(w, "# Camera list with one line of data per camera:")?;
        writeln!(w, "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]")?;
        for c in m.cameras.values() {
            let ps: Vec<String> = c.params.iter().map(|v| v.to_string()).collect();
            writeln!(
                w,
                "{} {} {} {} {}",
                c.id,
                c.model,
                c.width,
                c.height,
                ps.join(" ")
            )?;
        }
        Ok(())
    })
    .map_err(io(&p))?;
    let p = dir.join("images.txt");
    write_atomic_with(&p, |w| {
        writeln!(w, "# Image list with two lines of data per image:")?;
        writeln!(
            w,
            "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME"
        )?;
        writeln!(w, "#   POINTS2D[] as (X, Y, POINT3D_ID)")?;
        for im in m.images.values() {
            let q = im.qvec;
            let t = im.pose.translation;
            writeln!(
                w,
                "{} {} {} {} {} {} {} {} {} {}",
                im.id, q[0], q[1], q[2], q[3], t.x, t.y, t.z, im.camera_id, im.name
            )?;
            let pts: Vec<String> = im
                .points2d
                .iter()
                .map(|p| {
                    let (x, y, pid) = point2d_to_file(p);
                    format!("{x} {y} {pid}")
                })
                .collect();
            writeln!(w, "{}", pts.join(" "))?;
        }
        Ok(())
    })
    .map_err(io(&p))?;
    let p = dir.join("points3D.txt");
    write_atomic_with(&p, |w| {
        writeln!(w, "# 3D point list with one line of data per point:")?;
        writeln!(
            w,
            "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)"
        )?;
        for pt in m.points3d.values() {
            let tr: Vec<String> = pt.track.iter().map(|(a, b)| format!("{a} {b}")).collect();
            writeln!(
                w,
                "{} {} {} {} {} {} {} {} {}",
                pt.id,
                pt.xyz.x,
                pt.xyz.y,
                pt.xyz.z,
                pt.rgb[0],
                pt.rgb[1],
                pt.rgb[2],
                pt.error,
                tr.join(" ")
            )?;
        }
        Ok(())
    })
    .map_err(io(&p))
}

// ---------------------------------------------------------------- binary

struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
    path: &'a Path,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], ColmapError> {
        if self.bytes.len() - self.pos < n {
            return Err(ColmapError::Binary {
                path: self.path.to_path_buf(),
                offset: self.pos,
                why: format!(
                    "need {n} bytes for {what}, {} left",
                    self.bytes.len() - self.pos
                ),
            });
        }
        let s = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn u64(&mut self, what: &str) -> Result<u64, ColmapError> {
        let mut b = [0u8; 8];
        b.copy_from_slice(self.take(8, what)?);
        Ok(u64::from_le_bytes(b))
    }
    fn i64(&mut self, what: &str) -> Result<i64, ColmapError> {
        Ok(self.u64(what)? as i64)
    }
    fn i32(&mut self, what: &str) -> Result<i32, ColmapError> {
        let mut b = [0u8; 4];
        b.copy_from_slice(self.take(4, what)?);
        Ok(i32::from_le_bytes(b))
    }
    fn u32(&mut self, what: &str) -> Result<u32, ColmapError> {
        Ok(self.i32(what)? as u32)
    }
    fn f64(&mut self, what: &str) -> Result<f64, ColmapError> {
        Ok(f64::from_bits(self.u64(what)?))
    }
    fn u8(&mut self, what: &str) -> Result<u8, ColmapError> {
        Ok(self.take(1, what)?[0])
    }
    /// A count whose records need at least `min_bytes` each: rejects counts the file cannot hold.
    fn count(&mut self, what: &str, min_bytes: usize) -> Result<usize, ColmapError> {
        let at = self.pos;
        let n = self.u64(what)?;
        let left = (self.bytes.len() - self.pos) as u64;
        if n.saturating_mul(min_bytes as u64) > left {
            return Err(ColmapError::Binary {
                path: self.path.to_path_buf(),
                offset: at,
                why: format!("{what} = {n} does not fit in the {left} remaining bytes"),
            });
        }
        Ok(n as usize)
    }
    fn fail(&self, why: String) -> ColmapError {
        ColmapError::Binary {
            path: self.path.to_path_buf(),
            offset: self.pos,
            why,
        }
    }
    fn done(&self) -> Result<(), ColmapError> {
        if self.pos != self.bytes.len() {
            return Err(self.fail(format!("{} trailing bytes", self.bytes.len() - self.pos)));
        }
        Ok(())
    }
}

/// Reads a binary table: a `u64` count `what` (each record at least `min_record` bytes), then the
/// records `record` reads, keyed by their id; the bytes must end with the last record.
fn read_table<K: Ord, V>(
    bytes: &[u8],
    path: &Path,
    what: &str,
    min_record: usize,
    mut record: impl FnMut(&mut Reader) -> Result<(K, V), ColmapError>,
) -> Result<BTreeMap<K, V>, ColmapError> {
    let mut r = Reader {
        bytes,
        pos: 0,
        path,
    };
    let n = r.count(what, min_record)?;
    let mut out = BTreeMap::new();
    for _ in 0..n {
        let (k, v) = record(&mut r)?;
        out.insert(k, v);
    }
    r.done()?;
    Ok(out)
}

fn read_bytes(path: &Path) -> Result<Vec<u8>, ColmapError> {
    let bytes = std::fs::read(path).map_err(|cause| TextFileError::Io {
        path: path.to_path_buf(),
        cause,
    })?;
    Ok(bytes)
}

/// Parses `cameras.bin`.
pub fn parse_cameras_bin(
    bytes: &[u8],
    path: &Path,
) -> Result<BTreeMap<u32, ColmapCamera>, ColmapError> {
    read_table(bytes, path, "num_cameras", 24, |r| {
        let id = r.u32("camera_id")?;
        let mid = r.i32("model_id")?;
        let (_, name, np) =
            model_by_id(mid).ok_or_else(|| r.fail(format!("unknown camera model id {mid}")))?;
        let width = r.u64("width")?;
        let height = r.u64("height")?;
        let params = (0..np).map(|_| r.f64("params")).collect::<Result<_, _>>()?;
        Ok((
            id,
            ColmapCamera {
                id,
                model: name.to_string(),
                width,
                height,
                params,
            },
        ))
    })
}

/// Parses `images.bin`.
pub fn parse_images_bin(
    bytes: &[u8],
    path: &Path,
) -> Result<BTreeMap<u32, ColmapImage>, ColmapError> {
    read_table(bytes, path, "num_reg_images", 4 + 56 + 4 + 1 + 8, |r| {
        let id = r.u32("image_id")?;
        let mut v = [0.0; 7];
        for x in v.iter_mut() {
            *x = r.f64("qvec/tvec")?;
        }
        let camera_id = r.u32("camera_id")?;
        let mut name = Vec::new();
        loop {
            let c = r.u8("name")?;
            if c == 0 {
                break;
            }
            name.push(c);
        }
        let name = String::from_utf8(name).map_err(|_| r.fail("image name is not UTF-8".into()))?;
        let np = r.count("num_points2D", 24)?;
        let mut points2d = Vec::with_capacity(np);
        for _ in 0..np {
            let x = r.f64("x")?;
            let y = r.f64("y")?;
            let pid = r.i64("point3D_id")?;
            points2d.push(point2d_from_file(x, y, pid));
        }
        let qvec = [v[0], v[1], v[2], v[3]];
        let pose = pose_from(qvec, [v[4], v[5], v[6]])
            .map_err(|why| r.fail(format!("image {id}: {why}")))?;
        Ok((
            id,
            ColmapImage {
                id,
                pose,
                qvec,
                camera_id,
                name,
                points2d,
            },
        ))
    })
}

/// Parses `points3D.bin`.
pub fn parse_points3d_bin(
    bytes: &[u8],
    path: &Path,
) -> Result<BTreeMap<u64, ColmapPoint3D>, ColmapError> {
    read_table(bytes, path, "num_points", 8 + 24 + 3 + 8 + 8, |r| {
        let id = r.u64("point3D_id")?;
        let xyz = Vector3::new(r.f64("x")?, r.f64("y")?, r.f64("z")?);
        let rgb = [r.u8("r")?, r.u8("g")?, r.u8("b")?];
        let error = r.f64("error")?;
        let nt = r.count("track_length", 8)?;
        let track = (0..nt)
            .map(|_| Ok((r.u32("image_id")?, r.u32("point2D_idx")?)))
            .collect::<Result<_, ColmapError>>()?;
        Ok((
            id,
            ColmapPoint3D {
                id,
                xyz,
                rgb,
                error,
                track,
            },
        ))
    })
}

/// Reads a binary model (`cameras.bin`, `images.bin`, `points3D.bin`) from `dir`.
pub fn read_binary_model(dir: &Path) -> Result<ColmapModel, ColmapError> {
    let (c, i, p) = (
        dir.join("cameras.bin"),
        dir.join("images.bin"),
        dir.join("points3D.bin"),
    );
    Ok(ColmapModel {
        cameras: parse_cameras_bin(&read_bytes(&c)?, &c)?,
        images: parse_images_bin(&read_bytes(&i)?, &i)?,
        points3d: parse_points3d_bin(&read_bytes(&p)?, &p)?,
    })
}

/// Reads the model in `dir`, binary if `cameras.bin` exists, else text.
pub fn read_model(dir: &Path) -> Result<ColmapModel, ColmapError> {
    if dir.join("cameras.bin").exists() {
        read_binary_model(dir)
    } else if dir.join("cameras.txt").exists() {
        read_text_model(dir)
    } else {
        Err(ColmapError::NoModel {
            dir: dir.to_path_buf(),
        })
    }
}

/// Writes a binary model to `dir` (each file atomically). Errors on camera models COLMAP lacks or
/// names with a NUL byte.
pub fn write_binary_model(dir: &Path, m: &ColmapModel) -> Result<(), ColmapError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |cause| ColmapError::from(TextFileError::Io { path, cause })
    };
    let mut b = Vec::new();
    b.extend((m.cameras.len() as u64).to_le_bytes());
    for c in m.cameras.values() {
        let (mid, _, np) = model_by_name(&c.model).ok_or_else(|| ColmapError::Camera {
            id: c.id,
            why: format!("unknown model {}", c.model),
        })?;
        if c.params.len() != np {
            return Err(ColmapError::Camera {
                id: c.id,
                why: format!("{} takes {np} parameters, has {}", c.model, c.params.len()),
            });
        }
        b.extend(c.id.to_le_bytes());
        b.extend(mid.to_le_bytes());
        b.extend(c.width.to_le_bytes());
        b.extend(c.height.to_le_bytes());
        c.params.iter().for_each(|v| b.extend(v.to_le_bytes()));
    }
    let p = dir.join("cameras.bin");
    write_atomic(&p, &b).map_err(io(&p))?;
    let mut b = Vec::new();
    b.extend((m.images.len() as u64).to_le_bytes());
    for im in m.images.values() {
        if im.name.as_bytes().contains(&0) {
            return Err(TextFileError::Io {
                path: dir.join("images.bin"),
                cause: std::io::Error::other(format!("image {} name contains NUL", im.id)),
            }
            .into());
        }
        b.extend(im.id.to_le_bytes());
        im.qvec.iter().for_each(|v| b.extend(v.to_le_bytes()));
        im.pose
            .translation
            .iter()
            .for_each(|v| b.extend(v.to_le_bytes()));
        b.extend(im.camera_id.to_le_bytes());
        b.extend(im.name.as_bytes());
        b.push(0);
        b.extend((im.points2d.len() as u64).to_le_bytes());
        for p in &im.points2d {
            let (x, y, pid) = point2d_to_file(p);
            b.extend(x.to_le_bytes());
            b.extend(y.to_le_bytes());
            b.extend(pid.to_le_bytes());
        }
    }
    let p = dir.join("images.bin");
    write_atomic(&p, &b).map_err(io(&p))?;
    let mut b = Vec::new();
    b.extend((m.points3d.len() as u64).to_le_bytes());
    for pt in m.points3d.values() {
        b.extend(pt.id.to_le_bytes());
        pt.xyz.iter().for_each(|v| b.extend(v.to_le_bytes()));
        b.extend(pt.rgb);
        b.extend(pt.error.to_le_bytes());
        b.extend((pt.track.len() as u64).to_le_bytes());
        for (i, j) in &pt.track {
            b.extend(i.to_le_bytes());
            b.extend(j.to_le_bytes());
        }
    }
    let p = dir.join("points3D.bin");
    write_atomic(&p, &b).map_err(io(&p))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> ColmapModel {
        let mut m = ColmapModel::default();
        m.cameras.insert(
            1,
            ColmapCamera {
                id: 1,
                model: "SIMPLE_RADIAL".into(),
                width: 640,
                height: 480,
                params: vec![525.5, 320.5, 240.5, -0.01],
            },
        );
        m.cameras.insert(
            2,
            ColmapCamera {
                id: 2,
                model: "PINHOLE".into(),
                width: 160,
                height: 120,
                params: vec![131.0, 130.5, 80.0, 60.0],
            },
        );
        let q = Quat::new(0.9, 0.1, -0.3, 0.2).normalized().unwrap();
        for id in [3u32, 7] {
            m.images.insert(
                id,
                ColmapImage {
                    id,
                    pose: CamFromWorld::from_quat(&q, Vector3::new(0.1 * id as f64, -0.25, 1.5)),
                    qvec: q.to_array(),
                    camera_id: 1 + id % 2,
                    name: format!("seq-01/frame-{id:06}.color.png"),
                    points2d: vec![
                        (Vector2::new(10.25, 20.75), Some(5)),
                        (Vector2::new(-0.25, 479.0), None),
                    ],
                },
            );
        }
        m.images.get_mut(&7).unwrap().points2d.clear();
        m.points3d.insert(
            5,
            ColmapPoint3D {
                id: 5,
                xyz: Vector3::new(1.0, -2.0, 3.25),
                rgb: [1, 2, 250],
                error: 0.75,
                track: vec![(3, 0)],
            },
        );
        m.points3d.insert(
            9,
            ColmapPoint3D {
                id: 9,
                xyz: Vector3::new(0.5, 0.0, 1e-3),
                rgb: [0, 0, 0],
                error: 0.0,
                track: vec![],
            },
        );
        m
    }

    fn same(a: &ColmapModel, b: &ColmapModel) {
        assert_eq!(a.cameras, b.cameras);
        assert_eq!(a.points3d, b.points3d);
        assert_eq!(a.images.len(), b.images.len());
        for (x, y) in a.images.values().zip(b.images.values()) {
            assert_eq!(
                (x.id, x.camera_id, &x.name, x.qvec),
                (y.id, y.camera_id, &y.name, y.qvec)
            );
            assert!((x.pose.rotation - y.pose.rotation).abs().max() < 1e-15);
            assert_eq!(x.pose.translation, y.pose.translation);
            assert_eq!(x.points2d.len(), y.points2d.len());
            for (p, q) in x.points2d.iter().zip(&y.points2d) {
                assert!((p.0 - q.0).norm() < 1e-12 && p.1 == q.1);
            }
        }
    }

    fn tmpdir(name: &str) -> PathBuf {
        std::env::temp_dir().join(format!("descsynth-colmap-{}-{name}", std::process::id()))
    }

    #[test]
    fn text_and_binary_round_trip() {
        let m = model();
        let (dt, db) = (tmpdir("txt"), tmpdir("bin"));
        write_text_model(&dt, &m).unwrap();
        write_binary_model(&db, &m).unwrap();
        let t = read_model(&dt).unwrap();
        let b = read_model(&db).unwrap();
        same(&m, &t);
        same(&m, &b);
        // text -> binary -> text is stable
        write_binary_model(&dt, &t).unwrap();
        same(&read_binary_model(&dt).unwrap(), &m);
        // the camera converts to our pixel convention
        let c = m.cameras[&1].to_camera().unwrap();
        assert_eq!(c.linear_params(), (525.5, 525.5, 320.0, 240.0));
        assert!(matches!(
            read_model(&tmpdir("none")),
            Err(ColmapError::NoModel { .. })
        ));
        std::fs::remove_dir_all(dt).unwrap();
        std::fs::remove_dir_all(db).unwrap();
    }

    #[test]
    fn corrupt_binary_never_panics() {
        let db = tmpdir("corrupt");
        write_binary_model(&db, &model()).unwrap();
        let p = db.join("images.bin");
        let bytes = std::fs::read(&p).unwrap();
        for cut in 0..bytes.len() {
            assert!(
                parse_images_bin(&bytes[..cut], &p).is_err(),
                "truncated at {cut}"
            );
        }
        let pts = std::fs::read(db.join("points3D.bin")).unwrap();
        let cams = std::fs::read(db.join("cameras.bin")).unwrap();
        let mut rng = crate::util::rng::Rng::new(4);
        for _ in 0..2000 {
            for src in [&bytes, &pts, &cams] {
                let mut b = src.clone();
                let i = rng.below(b.len());
                b[i] = rng.next_u64() as u8;
                let _ = parse_images_bin(&b, &p);
                let _ = parse_points3d_bin(&b, &p);
                let _ = parse_cameras_bin(&b, &p);
            }
        }
        let mut huge = bytes.clone();
        huge[..8].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(parse_images_bin(&huge, &p)
            .unwrap_err()
            .to_string()
            .contains("does not fit"));
        std::fs::remove_dir_all(db).unwrap();
    }

    #[test]
    fn text_errors_name_the_line() {
        let p = Path::new("cameras.txt");
        let e = parse_cameras_txt("# c\n1 PINHOLE 640 480 1 2 3\n", p)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("cameras.txt:2") && e.contains("4 parameters"),
            "{e}"
        );
        let e = parse_cameras_txt("1 WEIRD 640 480 1\n", p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown camera model"));
        let pi = Path::new("images.txt");
        let e = parse_images_txt("1 0 0 0 0 0 0 0 1 a.png\n\n", pi)
            .unwrap_err()
            .to_string();
        assert!(e.contains("images.txt:1"), "{e}");
        let e = parse_images_txt("1 1 0 0 0 0 0 0 1 a.png\n1.0 2.0\n", pi)
            .unwrap_err()
            .to_string();
        assert!(e.contains("images.txt:2"), "{e}");
    }
}
