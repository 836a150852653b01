//! Parameter lists: `"type name" [ values ]`, typed, with their line, and a record of which
//! were used so that every unsupported one can be reported.

use super::lexer::{Tok, Token};
use super::spectrum;
use crate::format::{Emission, EmissionSpectrum};
use crate::SceneError;
use std::cell::Cell;
use std::path::{Path, PathBuf};

#[derive(Clone, Debug)]
pub enum Values {
    Nums(Vec<f64>),
    Strs(Vec<String>),
    Bools(Vec<bool>),
}

#[derive(Clone, Debug)]
pub struct Param {
    pub ty: String,
    pub name: String,
    pub values: Values,
    pub line: usize,
    pub used: Cell<bool>,
}

#[derive(Clone, Debug, Default)]
pub struct ParamSet {
    pub params: Vec<Param>,
    pub file: PathBuf,
}

pub fn err(path: &Path, line: usize, msg: impl Into<String>) -> SceneError {
    SceneError::Syntax {
        path: path.to_path_buf(),
        line: Some(line),
        message: msg.into(),
    }
}

const TYPES: &[&str] = &[
    "integer",
    "float",
    "point2",
    "vector2",
    "point3",
    "vector3",
    "normal3",
    "normal",
    "point",
    "vector",
    "color",
    "rgb",
    "spectrum",
    "bool",
    "string",
    "texture",
    "blackbody",
];

/// Parses parameters starting at `toks[*i]` until the next token that is not a quoted
/// declaration.
pub fn parse(path: &Path, toks: &[Token], i: &mut usize) -> Result<ParamSet, SceneError> {
    let mut set = ParamSet {
        params: Vec::new(),
        file: path.to_path_buf(),
    };
    while let Some(Token {
        tok: Tok::Str(decl),
        line,
    }) = toks.get(*i)
    {
        let line = *line;
        let words: Vec<&str> = decl.split_whitespace().collect();
        let [ty, name] = words[..] else {
            // Not a declaration: the caller's next argument (a string argument).
            break;
        };
        if !TYPES.contains(&ty) {
            return Err(err(
                path,
                line,
                format!("unknown parameter type `{ty}` in \"{decl}\""),
            ));
        }
        *i += 1;
        let mut nums = Vec::new();
        let mut strs = Vec::new();
        let mut bools = Vec::new();
        let mut push = |t: &Token| -> Result<(), SceneError> {
            match &t.tok {
                Tok::Num(v) => nums.push(*v),
                Tok::Str(s) if ty == "bool" => match s.as_str() {
                    "true" => bools.push(true),
                    "false" => bools.push(false),
                    _ => {
                        return Err(err(
                            path,
                            t.line,
                            format!("\"{decl}\": `{s}` is not true or false"),
                        ))
                    }
                },
                Tok::Word(w) if ty == "bool" && (w == "true" || w == "false") => {
                    bools.push(w == "true")
                }
                Tok::Str(s) => strs.push(s.clone()),
                other => {
                    return Err(err(
                        path,
                        t.line,
                        format!("\"{decl}\": unexpected {other:?} among the values"),
                    ))
                }
            }
            Ok(())
        };
        match toks.get(*i) {
            Some(Token { tok: Tok::Open, .. }) => {
                *i += 1;
                loop {
                    match toks.get(*i) {
                        Some(Token {
                            tok: Tok::Close, ..
                        }) => {
                            *i += 1;
                            break;
                        }
                        Some(t) => {
                            push(t)?;
                            *i += 1;
                        }
                        None => {
                            return Err(err(
                                path,
                                line,
                                format!("\"{decl}\": the value list is not closed with `]`"),
                            ))
                        }
                    }
                }
            }
            Some(
                t @ Token {
                    tok: Tok::Num(_) | Tok::Str(_) | Tok::Word(_),
                    ..
                },
            ) => {
                push(t)?;
                *i += 1;
            }
            _ => return Err(err(path, line, format!("\"{decl}\" has no value"))),
        }
        let values = match ty {
            "bool" => Values::Bools(bools),
            "string" | "texture" => Values::Strs(strs),
            "spectrum" if !strs.is_empty() => Values::Strs(strs),
            _ => {
                if !strs.is_empty() {
                    return Err(err(
                        path,
                        line,
                        format!("\"{decl}\" expects numbers, got a string"),
                    ));
                }
                Values::Nums(nums)
            }
        };
        set.params.push(Param {
            ty: ty.to_string(),
            name: name.to_string(),
            values,
            line,
            used: Cell::new(false),
        });
    }
    Ok(set)
}

impl ParamSet {
    fn find(&self, name: &str) -> Option<&Param> {
        let p = self.params.iter().rev().find(|p| p.name == name)?;
        p.used.set(true);
        Some(p)
    }

    pub fn line_of(&self, name: &str) -> Option<usize> {
        self.params
            .iter()
            .rev()
            .find(|p| p.name == name)
            .map(|p| p.line)
    }

    fn nums(
        &self,
        name: &str,
        types: &[&str],
        arity: Option<usize>,
    ) -> Result<Option<(&[f64], usize)>, SceneError> {
        let Some(p) = self.find(name) else {
            return Ok(None);
        };
        if !types.contains(&p.ty.as_str()) {
            return Err(err(
                &self.file,
                p.line,
                format!(
                    "parameter `{name}` has type {}, expected {}",
                    p.ty,
                    types.join(" or ")
                ),
            ));
        }
        let Values::Nums(v) = &p.values else {
            return Err(err(
                &self.file,
                p.line,
                format!("parameter `{name}` expects numbers"),
            ));
        };
        if let Some(n) = arity {
            if v.len() != n {
                return Err(err(
                    &self.file,
                    p.line,
                    format!("parameter `{name}` needs {n} value(s), got {}", v.len()),
                ));
            }
        }
        Ok(Some((v.as_slice(), p.line)))
    }

    pub fn float(&self, name: &str, default: f64) -> Result<f64, SceneError> {
        Ok(self
            .nums(name, &["float"], Some(1))?
            .map_or(default, |(v, _)| v[0]))
    }

    pub fn float_opt(&self, name: &str) -> Result<Option<(f64, usize)>, SceneError> {
        Ok(self
            .nums(name, &["float"], Some(1))?
            .map(|(v, l)| (v[0], l)))
    }

    pub fn int(&self, name: &str, default: i64) -> Result<i64, SceneError> {
        match self.nums(name, &["integer"], Some(1))? {
            None => Ok(default),
            Some((v, line)) => {
                if v[0].fract() != 0.0 {
                    return Err(err(
                        &self.file,
                        line,
                        format!("parameter `{name}` must be an integer"),
                    ));
                }
                Ok(v[0] as i64)
            }
        }
    }

    pub fn ints(&self, name: &str) -> Result<Option<Vec<i64>>, SceneError> {
        match self.nums(name, &["integer"], None)? {
            None => Ok(None),
            Some((v, line)) => {
                if v.iter().any(|x| x.fract() != 0.0) {
                    return Err(err(
                        &self.file,
                        line,
                        format!("parameter `{name}` must hold integers"),
                    ));
                }
                Ok(Some(v.iter().map(|&x| x as i64).collect()))
            }
        }
    }

    pub fn floats(
        &self,
        name: &str,
        types: &[&str],
        multiple_of: usize,
    ) -> Result<Option<Vec<f64>>, SceneError> {
        match self.nums(name, types, None)? {
            None => Ok(None),
            Some((v, line)) => {
                if v.len() % multiple_of != 0 {
                    return Err(err(
                        &self.file,
                        line,
                        format!(
                            "parameter `{name}` needs a multiple of {multiple_of} values, got {}",
                            v.len()
                        ),
                    ));
                }
                Ok(Some(v.to_vec()))
            }
        }
    }

    pub fn point3(&self, name: &str, default: [f64; 3]) -> Result<[f64; 3], SceneError> {
        Ok(self
            .nums(
                name,
                &["point3", "point", "vector3", "vector", "normal", "normal3"],
                Some(3),
            )?
            .map_or(default, |(v, _)| [v[0], v[1], v[2]]))
    }

    pub fn string(&self, name: &str) -> Result<Option<String>, SceneError> {
        let Some(p) = self.find(name) else {
            return Ok(None);
        };
        match &p.values {
            Values::Strs(s) if s.len() == 1 && (p.ty == "string" || p.ty == "texture") => {
                Ok(Some(s[0].clone()))
            }
            _ => Err(err(
                &self.file,
                p.line,
                format!("parameter `{name}` must be one string"),
            )),
        }
    }

    /// A `string` parameter of `n` values, and its line.
    pub fn strings(
        &self,
        name: &str,
        n: usize,
    ) -> Result<Option<(Vec<String>, usize)>, SceneError> {
        let Some(p) = self.find(name) else {
            return Ok(None);
        };
        match &p.values {
            Values::Strs(s) if s.len() == n && p.ty == "string" => Ok(Some((s.clone(), p.line))),
            _ => Err(err(
                &self.file,
                p.line,
                format!("parameter `{name}` must be {n} strings"),
            )),
        }
    }

    pub fn bool(&self, name: &str, default: bool) -> Result<bool, SceneError> {
        let Some(p) = self.find(name) else {
            return Ok(default);
        };
        match &p.values {
            Values::Bools(b) if b.len() == 1 => Ok(b[0]),
            _ => Err(err(
                &self.file,
                p.line,
                format!("parameter `{name}` must be one bool"),
            )),
        }
    }

    /// Whether a parameter is a texture reference (unsupported: reported by the caller).
    pub fn is_texture(&self, name: &str) -> bool {
        self.params
            .iter()
            .any(|p| p.name == name && p.ty == "texture")
    }

    /// A colour from `rgb`, `blackbody`, `spectrum` (sampled or named) or a single float.
    /// `emitter` chooses how a sampled spectrum becomes RGB (normalised to luminance 1 for
    /// a light, under a D65-like illuminant for a reflectance).
    pub fn colour(&self, name: &str, emitter: bool) -> Result<Option<[f64; 3]>, SceneError> {
        let Some(p) = self.find(name) else {
            return Ok(None);
        };
        let bad = |m: &str| err(&self.file, p.line, format!("parameter `{name}`: {m}"));
        let c = match (&p.ty[..], &p.values) {
            ("rgb" | "color", Values::Nums(v)) => {
                if v.len() != 3 {
                    return Err(bad(&format!("rgb needs 3 values, got {}", v.len())));
                }
                if v.iter().any(|x| *x < 0.0) {
                    return Err(bad("rgb values must be >= 0"));
                }
                [v[0], v[1], v[2]]
            }
            ("blackbody", Values::Nums(v)) => {
                if v.len() != 1 || v[0] <= 0.0 {
                    return Err(bad("blackbody needs one temperature in kelvin, > 0"));
                }
                spectrum::blackbody_rgb(v[0])
            }
            ("spectrum", Values::Nums(v)) => {
                if v.len() == 1 {
                    [v[0]; 3]
                } else if v.len() % 2 != 0 || v.is_empty() {
                    return Err(bad("a sampled spectrum needs (wavelength, value) pairs"));
                } else {
                    let pairs: Vec<(f64, f64)> = v.chunks(2).map(|c| (c[0], c[1])).collect();
                    if emitter {
                        spectrum::emission_rgb(&pairs)
                    } else {
                        spectrum::reflectance_rgb(&pairs)
                    }
                }
            }
            ("spectrum", Values::Strs(s)) => match spectrum::named_rgb(&s[0]) {
                Some(c) => c,
                None => return Err(bad(&format!("unknown named spectrum or spectrum file `{}` (only pbrt-v4's named metals, glasses and standard illuminants are built in)", s[0]))),
            },
            ("float", Values::Nums(v)) if v.len() == 1 => [v[0]; 3],
            (ty, _) => return Err(bad(&format!("type {ty} is not a colour"))),
        };
        Ok(Some(c))
    }

    /// A light's emission `name` times `scale`: a black body or a sampled spectrum kept as
    /// such (the spectral mode uses it whole), any other colour as RGB (see `colour`).
    pub fn emission(&self, name: &str, scale: f64) -> Result<Option<Emission>, SceneError> {
        if let Some(p) = self.find(name) {
            if let ("blackbody", Values::Nums(v)) = (&p.ty[..], &p.values) {
                if v.len() == 1 && v[0] > 0.0 {
                    return Ok(Some(Emission::Spectrum(EmissionSpectrum {
                        blackbody: Some(v[0]),
                        spectrum: None,
                        luminance: scale,
                    })));
                }
            }
        }
        if let Some(pairs) = self.sampled(name) {
            return Ok(Some(Emission::Spectrum(EmissionSpectrum {
                blackbody: None,
                spectrum: Some(pairs),
                luminance: scale,
            })));
        }
        Ok(self
            .colour(name, true)?
            .map(|c| Emission::Rgb(c.map(|v| v * scale))))
    }

    /// A parameter given as a sampled spectrum (inline pairs or a spectrum file's), as
    /// `[nm, value]` pairs; `None` for any other form. More pairs than the 471 whole nm
    /// from 360 to 830 (in increasing order) come back as the first and last pairs and the
    /// spectrum at each of those between them, which is what both modes read of it: what
    /// each shape or material carries is bounded however long the file (an area light's
    /// spectrum is copied to each of its shapes). Others come back as given (the builder
    /// refuses pairs out of order).
    pub fn sampled(&self, name: &str) -> Option<Vec<[f64; 2]>> {
        let v = match self.find(name) {
            Some(p) if p.ty == "spectrum" => match &p.values {
                Values::Nums(v) if v.len() >= 2 && v.len() % 2 == 0 => v,
                _ => return None,
            },
            _ => return None,
        };
        let pairs: Vec<(f64, f64)> = v.chunks(2).map(|c| (c[0], c[1])).collect();
        if pairs.len() <= 471 || !pairs.windows(2).all(|w| w[0].0 < w[1].0) {
            return Some(pairs.iter().map(|&(l, x)| [l, x]).collect());
        }
        // The first and last pairs, and each whole nm from 360 to 830 between them: the same
        // values at every nm whether the spectrum is read with its end values beyond it (an
        // index) or 0 (a light).
        let (first, last) = (pairs[0], pairs[pairs.len() - 1]);
        let at = rackfocus_core::spectrum::each_nm(&pairs, rackfocus_core::spectrum::Beyond::Ends);
        let inside = (360..=830)
            .zip(at)
            .map(|(l, v)| [f64::from(l), v])
            .filter(|&[l, _]| first.0 < l && l < last.0);
        Some(
            std::iter::once([first.0, first.1])
                .chain(inside)
                .chain(std::iter::once([last.0, last.1]))
                .collect(),
        )
    }

    /// The name a `spectrum` parameter gives (one of pbrt-v4's named spectra), if any.
    pub fn spectrum_name(&self, name: &str) -> Option<&str> {
        match self.find(name) {
            Some(p) if p.ty == "spectrum" => match &p.values {
                Values::Strs(s) if s.len() == 1 => Some(&s[0]),
                _ => None,
            },
            _ => None,
        }
    }

    /// An index of refraction (eta, k) as RGB: `rgb`, a float, a named spectrum, or a
    /// sampled one (a file's, read at import) at 650, 550 and 450 nm.
    pub fn index_rgb(&self, name: &str) -> Result<Option<[f64; 3]>, SceneError> {
        match self.find(name) {
            Some(p) if p.ty == "spectrum" => match &p.values {
                Values::Nums(v) if v.len() >= 2 && v.len() % 2 == 0 => {
                    let pairs: Vec<(f64, f64)> = v.chunks(2).map(|c| (c[0], c[1])).collect();
                    Ok(Some(spectrum::index_rgb(&pairs)))
                }
                _ => self.colour(name, false),
            },
            _ => self.colour(name, false),
        }
    }

    /// Names of parameters never read: each becomes a warning.
    pub fn unused(&self) -> Vec<(String, usize)> {
        self.params
            .iter()
            .filter(|p| !p.used.get())
            .map(|p| (format!("\"{} {}\"", p.ty, p.name), p.line))
            .collect()
    }
}
