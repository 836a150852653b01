//! Triangle meshes from OBJ (through `tobj`) and PLY (ASCII and binary, parsed here: the
//! format is small and a hand parser reports the line or byte where a file goes wrong).

use super::SceneError;
use glam::DVec3;
use std::path::Path;

/// A triangle mesh in f64, before transformation.
#[derive(Clone, Debug, Default)]
pub struct MeshData {
    pub positions: Vec<DVec3>,
    pub normals: Option<Vec<DVec3>>,
    /// Texture coordinates per vertex, when the file has them.
    pub uvs: Option<Vec<[f64; 2]>>,
    pub indices: Vec<[u32; 3]>,
}

fn mesh_err(path: &Path, line: Option<usize>, message: impl Into<String>) -> SceneError {
    SceneError::Mesh {
        path: path.to_path_buf(),
        line,
        message: message.into(),
    }
}

impl MeshData {
    fn validate(self, path: &Path) -> Result<MeshData, SceneError> {
        if self.indices.is_empty() {
            return Err(mesh_err(path, None, "mesh has no triangles"));
        }
        if let Some(i) = self.positions.iter().position(|p| !p.is_finite()) {
            return Err(mesh_err(
                path,
                None,
                format!("vertex {i} has a non-finite coordinate"),
            ));
        }
        let n = self.positions.len() as u32;
        if let Some((f, _)) = self
            .indices
            .iter()
            .enumerate()
            .find(|(_, t)| t.iter().any(|&i| i >= n))
        {
            return Err(mesh_err(
                path,
                None,
                format!("face {f} refers to a vertex beyond the {n} vertices the file has"),
            ));
        }
        if let Some(ns) = &self.normals {
            if ns.len() != self.positions.len() {
                return Err(mesh_err(
                    path,
                    None,
                    "normal count differs from vertex count",
                ));
            }
        }
        Ok(self)
    }
}

/// Loads a mesh from bytes already read, choosing the format by extension; `NAME.ply.gz`
/// and `NAME.obj.gz` are gzip-compressed.
pub fn load_mesh(path: &Path, bytes: &[u8]) -> Result<MeshData, SceneError> {
    let ext = |p: &Path| {
        p.extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
    };
    let (inner, unzipped);
    let (format, bytes) = match ext(path).as_deref() {
        Some("gz") => {
            inner = Path::new(path.file_stem().unwrap_or_default()).to_path_buf();
            unzipped = gunzip(path, bytes)?;
            (ext(&inner), unzipped.as_slice())
        }
        e => (e.map(str::to_string), bytes),
    };
    let mesh =
        match format.as_deref() {
            Some("obj") => load_obj(path, bytes)?,
            Some("ply") => load_ply(path, bytes)?,
            _ => return Err(mesh_err(
                path,
                None,
                "unknown mesh format: the file name must end in .obj or .ply (or .ply.gz, .obj.gz)",
            )),
        };
    mesh.validate(path)
}

/// Decompresses a gzip file (all its members), refusing more than the scene's memory
/// budget of output.
fn gunzip(path: &Path, bytes: &[u8]) -> Result<Vec<u8>, SceneError> {
    use std::io::Read;
    if !bytes.starts_with(&[0x1f, 0x8b]) {
        return Err(mesh_err(
            path,
            None,
            "not a gzip file (the name ends in .gz but the data does not start as gzip does)",
        ));
    }
    let budget = rackfocus_core::limits::scene_memory();
    let mut out = Vec::new();
    flate2::read::MultiGzDecoder::new(bytes)
        .take(budget.saturating_add(1))
        .read_to_end(&mut out)
        .map_err(|e| mesh_err(path, None, format!("corrupt gzip data: {e}")))?;
    if out.len() as u64 > budget {
        return Err(mesh_err(
            path,
            None,
            format!(
                "decompresses to more than the scene memory budget of {} (--max-scene-memory)",
                rackfocus_core::limits::human(budget)
            ),
        ));
    }
    Ok(out)
}

fn load_obj(path: &Path, bytes: &[u8]) -> Result<MeshData, SceneError> {
    if std::str::from_utf8(bytes).is_err() {
        return Err(mesh_err(path, None, "malformed OBJ: the file is not text"));
    }
    let opts = tobj::LoadOptions {
        triangulate: true,
        single_index: true,
        ..Default::default()
    };
    let mut reader = std::io::BufReader::new(bytes);
    let (models, _) =
        tobj::load_obj_buf(&mut reader, &opts, |_| Ok((Vec::new(), Default::default())))
            .map_err(|e| mesh_err(path, None, format!("malformed OBJ: {e}")))?;
    let mut out = MeshData::default();
    let mut all_normals = true;
    let mut normals = Vec::new();
    let mut all_uvs = true;
    let mut uvs = Vec::new();
    for m in &models {
        let mesh = &m.mesh;
        let base = out.positions.len() as u32;
        if mesh.positions.len() % 3 != 0 {
            return Err(mesh_err(path, None, "malformed OBJ: incomplete vertex"));
        }
        out.positions.extend(
            mesh.positions
                .chunks_exact(3)
                .map(|p| DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64)),
        );
        if mesh.normals.len() == mesh.positions.len() && !mesh.normals.is_empty() {
            normals.extend(
                mesh.normals
                    .chunks_exact(3)
                    .map(|p| DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64)),
            );
        } else {
            all_normals = false;
        }
        if !mesh.texcoords.is_empty() && mesh.texcoords.len() / 2 == mesh.positions.len() / 3 {
            uvs.extend(
                mesh.texcoords
                    .chunks_exact(2)
                    .map(|t| [t[0] as f64, t[1] as f64]),
            );
        } else {
            all_uvs = false;
        }
        if mesh.indices.len() % 3 != 0 {
            return Err(mesh_err(path, None, "malformed OBJ: a face is incomplete"));
        }
        out.indices.extend(
            mesh.indices
                .chunks_exact(3)
                .map(|t| [t[0] + base, t[1] + base, t[2] + base]),
        );
    }
    if all_normals && !normals.is_empty() {
        out.normals = Some(normals);
    }
    if all_uvs && !uvs.is_empty() {
        out.uvs = Some(uvs);
    }
    Ok(out)
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum PlyFormat {
    Ascii,
    BinaryLe,
    BinaryBe,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum PlyType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl PlyType {
    fn parse(s: &str) -> Option<PlyType> {
        Some(match s {
            "char" | "int8" => PlyType::I8,
            "uchar" | "uint8" => PlyType::U8,
            "short" | "int16" => PlyType::I16,
            "ushort" | "uint16" => PlyType::U16,
            "int" | "int32" => PlyType::I32,
            "uint" | "uint32" => PlyType::U32,
            "float" | "float32" => PlyType::F32,
            "double" | "float64" => PlyType::F64,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            PlyType::I8 | PlyType::U8 => 1,
            PlyType::I16 | PlyType::U16 => 2,
            PlyType::I32 | PlyType::U32 | PlyType::F32 => 4,
            PlyType::F64 => 8,
        }
    }
}

#[derive(Clone, Debug)]
struct PlyProperty {
    name: String,
    ty: PlyType,
    /// `Some(count type)` for a list property.
    list: Option<PlyType>,
}

#[derive(Clone, Debug)]
struct PlyElement {
    name: String,
    count: usize,
    props: Vec<PlyProperty>,
}

/// Which element is being read, formatted only when an error needs it (formatting it for
/// every value made loading large meshes several times slower).
struct What<'a>(&'a str, usize, usize);

impl std::fmt::Display for What<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {} of {}", self.0, self.1, self.2)
    }
}

/// Reads scalar values from the body of a PLY file.
struct PlyBody<'a> {
    format: PlyFormat,
    bytes: &'a [u8],
    pos: usize,
    /// ASCII: tokens of the current line and the line number.
    tokens: Vec<&'a str>,
    tok: usize,
    line: usize,
    lines: std::iter::Peekable<std::str::Lines<'a>>,
}

impl<'a> PlyBody<'a> {
    fn read(&mut self, ty: PlyType, path: &Path, what: &What) -> Result<f64, SceneError> {
        match self.format {
            PlyFormat::Ascii => {
                while self.tok >= self.tokens.len() {
                    match self.lines.next() {
                        Some(l) => {
                            self.line += 1;
                            self.tokens = l.split_whitespace().collect();
                            self.tok = 0;
                        }
                        None => {
                            return Err(mesh_err(
                                path,
                                Some(self.line),
                                format!("truncated PLY: the file ends while reading {what}"),
                            ))
                        }
                    }
                }
                let t = self.tokens[self.tok];
                self.tok += 1;
                t.parse::<f64>().map_err(|_| {
                    mesh_err(
                        path,
                        Some(self.line),
                        format!("malformed PLY: `{t}` is not a number ({what})"),
                    )
                })
            }
            PlyFormat::BinaryLe | PlyFormat::BinaryBe => {
                let n = ty.size();
                if self.pos + n > self.bytes.len() {
                    return Err(mesh_err(
                        path,
                        None,
                        format!(
                            "truncated PLY: the file ends at byte {} while reading {what}",
                            self.bytes.len()
                        ),
                    ));
                }
                let b = &self.bytes[self.pos..self.pos + n];
                self.pos += n;
                let le = self.format == PlyFormat::BinaryLe;
                macro_rules! num {
                    ($t:ty) => {{
                        let arr: [u8; std::mem::size_of::<$t>()] = b.try_into().unwrap_or_default();
                        if le {
                            <$t>::from_le_bytes(arr) as f64
                        } else {
                            <$t>::from_be_bytes(arr) as f64
                        }
                    }};
                }
                Ok(match ty {
                    PlyType::I8 => b[0] as i8 as f64,
                    PlyType::U8 => b[0] as f64,
                    PlyType::I16 => num!(i16),
                    PlyType::U16 => num!(u16),
                    PlyType::I32 => num!(i32),
                    PlyType::U32 => num!(u32),
                    PlyType::F32 => num!(f32),
                    PlyType::F64 => num!(f64),
                })
            }
        }
    }
}

fn load_ply(path: &Path, bytes: &[u8]) -> Result<MeshData, SceneError> {
    let PlyHeader {
        format,
        elements,
        body_start,
        lines: header_lines,
    } = ply_header(path, bytes)?;
    let body = &bytes[body_start..];
    let text = if format == PlyFormat::Ascii {
        std::str::from_utf8(body)
            .map_err(|_| mesh_err(path, None, "malformed PLY: ASCII body is not text"))?
    } else {
        ""
    };
    let mut rd = PlyBody {
        format,
        bytes: body,
        pos: 0,
        tokens: Vec::new(),
        tok: 0,
        line: header_lines + 1,
        lines: text.lines().peekable(),
    };
    let mut sink = PlySink::default();
    for el in &elements {
        read_element(&mut rd, el, path, &mut sink)?;
    }
    let PlySink {
        mut out,
        normals,
        has_normals,
        uvs,
    } = sink;
    if has_normals {
        out.normals = Some(normals);
    }
    if !uvs.is_empty() && uvs.len() == out.positions.len() {
        out.uvs = Some(uvs);
    }
    Ok(out)
}

/// What a PLY header says: the body's format, its elements, where the body starts and how
/// many lines the header took.
struct PlyHeader {
    format: PlyFormat,
    elements: Vec<PlyElement>,
    body_start: usize,
    lines: usize,
}

fn ply_header(path: &Path, bytes: &[u8]) -> Result<PlyHeader, SceneError> {
    // The header is ASCII and ends with "end_header\n".
    let marker = b"end_header";
    let hdr_end = bytes
        .windows(marker.len())
        .position(|w| w == marker)
        .ok_or_else(|| mesh_err(path, Some(1), "malformed PLY: no `end_header` line"))?;
    let mut body_start = hdr_end + marker.len();
    if bytes.get(body_start) == Some(&b'\r') {
        body_start += 1;
    }
    if bytes.get(body_start) == Some(&b'\n') {
        body_start += 1;
    }
    let header = std::str::from_utf8(&bytes[..hdr_end])
        .map_err(|_| mesh_err(path, Some(1), "malformed PLY: the header is not text"))?;
    let mut format = None;
    let mut elements: Vec<PlyElement> = Vec::new();
    let mut header_lines = 0;
    for (i, line) in header.lines().enumerate() {
        header_lines = i + 1;
        let ln = Some(i + 1);
        let w: Vec<&str> = line.split_whitespace().collect();
        if i == 0 {
            if w.first() != Some(&"ply") {
                return Err(mesh_err(
                    path,
                    ln,
                    "not a PLY file: the first line must be `ply`",
                ));
            }
            continue;
        }
        match w.first().copied() {
            None | Some("comment") | Some("obj_info") => {}
            Some("format") => {
                format = Some(match w.get(1).copied() {
                    Some("ascii") => PlyFormat::Ascii,
                    Some("binary_little_endian") => PlyFormat::BinaryLe,
                    Some("binary_big_endian") => PlyFormat::BinaryBe,
                    other => {
                        return Err(mesh_err(
                            path,
                            ln,
                            format!("malformed PLY: unknown format {:?}", other.unwrap_or("")),
                        ))
                    }
                })
            }
            Some("element") => {
                let (Some(name), Some(count)) = (w.get(1), w.get(2).and_then(|c| c.parse().ok()))
                else {
                    return Err(mesh_err(
                        path,
                        ln,
                        "malformed PLY: `element NAME COUNT` expected",
                    ));
                };
                elements.push(PlyElement {
                    name: name.to_string(),
                    count,
                    props: Vec::new(),
                });
            }
            Some("property") => {
                let Some(el) = elements.last_mut() else {
                    return Err(mesh_err(
                        path,
                        ln,
                        "malformed PLY: property before any element",
                    ));
                };
                let prop = ply_property(path, ln, line, &w)?;
                el.props.push(prop);
            }
            Some(other) => {
                return Err(mesh_err(
                    path,
                    ln,
                    format!("malformed PLY: unknown header keyword `{other}`"),
                ))
            }
        }
    }
    let format = format
        .ok_or_else(|| mesh_err(path, None, "malformed PLY: no `format` line in the header"))?;
    Ok(PlyHeader {
        format,
        elements,
        body_start,
        lines: header_lines,
    })
}

/// One `property` line of a PLY header: a scalar or a list, its type and name.
fn ply_property(
    path: &Path,
    ln: Option<usize>,
    line: &str,
    w: &[&str],
) -> Result<PlyProperty, SceneError> {
    let bad = || {
        mesh_err(
            path,
            ln,
            format!("malformed PLY: bad property line `{line}`"),
        )
    };
    Ok(if w.get(1) == Some(&"list") {
        PlyProperty {
            list: Some(w.get(2).and_then(|t| PlyType::parse(t)).ok_or_else(bad)?),
            ty: w.get(3).and_then(|t| PlyType::parse(t)).ok_or_else(bad)?,
            name: w.get(4).ok_or_else(bad)?.to_string(),
        }
    } else {
        PlyProperty {
            list: None,
            ty: w.get(1).and_then(|t| PlyType::parse(t)).ok_or_else(bad)?,
            name: w.get(2).ok_or_else(bad)?.to_string(),
        }
    })
}

/// What the elements of a PLY body add up to.
#[derive(Default)]
struct PlySink {
    out: MeshData,
    normals: Vec<DVec3>,
    has_normals: bool,
    uvs: Vec<[f64; 2]>,
}

/// Reads every item of one element: vertices and faces are kept, others read past.
fn read_element(
    rd: &mut PlyBody,
    el: &PlyElement,
    path: &Path,
    sink: &mut PlySink,
) -> Result<(), SceneError> {
    let format = rd.format;
    let body_len = rd.bytes.len();
    let is_vertex = el.name == "vertex";
    let is_face = el.name == "face";
    let idx = |n: &str| el.props.iter().position(|p| p.name == n);
    let (ix, iy, iz) = (idx("x"), idx("y"), idx("z"));
    let (inx, iny, inz) = (idx("nx"), idx("ny"), idx("nz"));
    let iu = idx("u")
        .or(idx("s"))
        .or(idx("texture_u"))
        .or(idx("texture_s"));
    let iv = idx("v")
        .or(idx("t"))
        .or(idx("texture_v"))
        .or(idx("texture_t"));
    let has_uv = is_vertex && iu.is_some() && iv.is_some();
    if is_vertex {
        if ix.is_none() || iy.is_none() || iz.is_none() {
            return Err(mesh_err(
                path,
                None,
                "malformed PLY: vertex element lacks x, y or z",
            ));
        }
        sink.has_normals = inx.is_some() && iny.is_some() && inz.is_some();
        // A header may claim any count: reserve no more than the bytes could hold.
        sink.out.positions.reserve(el.count.min(body_len / 3 + 1));
    }
    if el.props.is_empty() {
        // Items of no properties take no bytes: whatever the count claims, there is
        // nothing to read (a count of 10^18 must not be counted through).
        return Ok(());
    }
    let mut vals = vec![0.0f64; el.props.len()];
    let mut list: Vec<f64> = Vec::new();
    for item in 0..el.count {
        for (k, p) in el.props.iter().enumerate() {
            let what = What(&el.name, item, el.count);
            match p.list {
                None => vals[k] = rd.read(p.ty, path, &what)?,
                Some(ct) => {
                    let n = rd.read(ct, path, &what)?;
                    if !(0.0..=1024.0).contains(&n) || n.fract() != 0.0 {
                        return Err(mesh_err(
                            path,
                            (format == PlyFormat::Ascii).then_some(rd.line),
                            format!("malformed PLY: bad list length {n} in {what}"),
                        ));
                    }
                    list.clear();
                    for _ in 0..n as usize {
                        list.push(rd.read(p.ty, path, &what)?);
                    }
                    if is_face && (p.name == "vertex_indices" || p.name == "vertex_index") {
                        if list.len() < 3 {
                            continue;
                        }
                        if list.iter().any(|&v| v < 0.0 || v.fract() != 0.0) {
                            return Err(mesh_err(
                                path,
                                (format == PlyFormat::Ascii).then_some(rd.line),
                                format!("malformed PLY: negative vertex index in {what}"),
                            ));
                        }
                        for j in 1..list.len() - 1 {
                            sink.out.indices.push([
                                list[0] as u32,
                                list[j] as u32,
                                list[j + 1] as u32,
                            ]);
                        }
                    }
                }
            }
        }
        if is_vertex {
            sink.out.positions.push(DVec3::new(
                vals[ix.unwrap_or(0)],
                vals[iy.unwrap_or(0)],
                vals[iz.unwrap_or(0)],
            ));
            if has_uv {
                sink.uvs
                    .push([vals[iu.unwrap_or(0)], vals[iv.unwrap_or(0)]]);
            }
            if sink.has_normals {
                sink.normals.push(DVec3::new(
                    vals[inx.unwrap_or(0)],
                    vals[iny.unwrap_or(0)],
                    vals[inz.unwrap_or(0)],
                ));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const ASCII: &str = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n";

    #[test]
    fn ascii_ply_quad_becomes_two_triangles() {
        let m = load_mesh(Path::new("q.ply"), ASCII.as_bytes()).unwrap();
        assert_eq!(m.positions.len(), 4);
        assert_eq!(m.indices, vec![[0, 1, 2], [0, 2, 3]]);
    }

    #[test]
    fn binary_ply_round_trip() {
        let mut b = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar uint vertex_indices\nend_header\n".to_vec();
        for v in [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0] {
            b.extend(v.to_le_bytes());
        }
        b.push(3);
        for i in [0u32, 1, 2] {
            b.extend(i.to_le_bytes());
        }
        let m = load_mesh(Path::new("t.ply"), &b).unwrap();
        assert_eq!(m.indices, vec![[0, 1, 2]]);
        // Truncation is reported, not a panic.
        let e = load_mesh(Path::new("t.ply"), &b[..b.len() - 3]).unwrap_err();
        assert!(e.to_string().contains("truncated PLY"), "{e}");
    }

    fn gzip(data: &[u8]) -> Vec<u8> {
        use std::io::Write;
        let mut z = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
        z.write_all(data).unwrap();
        z.finish().unwrap()
    }

    #[test]
    fn gzip_compressed_meshes_read_as_the_plain_ones() {
        let plain = load_mesh(Path::new("q.ply"), ASCII.as_bytes()).unwrap();
        let z = load_mesh(Path::new("q.ply.gz"), &gzip(ASCII.as_bytes())).unwrap();
        assert_eq!(plain.positions, z.positions);
        assert_eq!(plain.indices, z.indices);
        // Two members concatenated are one stream (as gzip -c a b > c makes).
        let (a, b) = ASCII.split_at(40);
        let mut two = gzip(a.as_bytes());
        two.extend(gzip(b.as_bytes()));
        assert_eq!(
            load_mesh(Path::new("q.ply.gz"), &two).unwrap().indices,
            plain.indices
        );
        for (bytes, want) in [
            (ASCII.as_bytes().to_vec(), "not a gzip file"),
            (gzip(ASCII.as_bytes())[..30].to_vec(), "corrupt gzip data"),
        ] {
            let e = load_mesh(Path::new("q.ply.gz"), &bytes)
                .unwrap_err()
                .to_string();
            assert!(e.contains(want) && e.contains("q.ply.gz"), "{e}");
        }
        let e = load_mesh(Path::new("q.txt.gz"), &gzip(b"x"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown mesh format"), "{e}");
    }

    #[test]
    fn truncated_ascii_ply_names_the_line() {
        let cut = &ASCII[..ASCII.len() - 12];
        let e = load_mesh(Path::new("q.ply"), cut.as_bytes()).unwrap_err();
        let s = e.to_string();
        assert!(
            s.contains("truncated PLY") && s.starts_with("q.ply:"),
            "{s}"
        );
    }

    #[test]
    fn obj_with_bad_index_is_an_error() {
        let e = load_mesh(Path::new("a.obj"), b"v 0 0 0\nv 1 0 0\nf 1 2 3\n").unwrap_err();
        assert!(e.to_string().contains("a.obj"), "{e}");
    }
}
