//! Shapes and lights of a scene, relative to the eye, with their area lights.

use crate::build::Builder;
use crate::format::{Emission, LightDesc, Scale, SceneFile, ShapeDesc, V3};
use crate::locate::Seg;
use crate::mesh;
use crate::SceneError;
use glam::{DVec3, Vec2, Vec3A};
use rackfocus_core::geometry::{AlphaMask, NO_ALPHA};
use rackfocus_core::geometry::{Geometry, PrimInfo, Sphere, Triangle, NO_LIGHT};
use rackfocus_core::light::Light;
use rackfocus_core::light::NO_SPECTRUM;
use rackfocus_core::spectrum::Beyond;
use rackfocus_core::spectrum::Dense;

mod curves;
use std::collections::BTreeMap;

/// What the shapes and lights build up: the geometry, the lights (area lights among them)
/// and whether any triangle has shading normals or texture coordinates.
#[derive(Default)]
struct Built {
    geom: Geometry,
    lights: Vec<Light>,
    /// The lights' emission spectra (see `Lights::with_spectra`).
    spectra: LightSpectra,
    any_normals: bool,
    any_uv: bool,
}

/// Each light's emission spectrum's index (`NO_SPECTRUM` for none; empty when no light has
/// one) and the spectra.
pub(super) type LightSpectra = (Vec<u32>, Vec<Dense>);

impl Built {
    /// Gives the lights from `first` on, the ones a shape or light description just made,
    /// the emission spectrum `spectrum`, if any.
    fn light_spectrum(&mut self, first: usize, spectrum: Option<Dense>) {
        let Some(d) = spectrum else { return };
        let (of, spectra) = &mut self.spectra;
        spectra.push(d);
        of.resize(first, NO_SPECTRUM);
        of.resize(self.lights.len(), spectra.len() as u32 - 1);
    }
}

/// The shape being built: where it is in the file (`shapes[i]`, `objects.NAME.shapes[i]`),
/// the eye (positions are made relative to it; the origin in an object), its material and
/// its emission.
struct Shaped {
    base: Vec<Seg>,
    eye: DVec3,
    mid: u32,
    emit: Option<(Vec3A, bool)>,
}

impl Shaped {
    fn at(&self, f: &'static str) -> Vec<Seg> {
        [&self.base[..], &[Seg::from(f)]].concat()
    }
    fn rel(&self, p: DVec3) -> Vec3A {
        (p - self.eye).as_vec3a()
    }
}

/// Each material name's index, and each material's emission (see `Builder::materials`).
type MaterialNames<'a> = (&'a BTreeMap<String, u32>, &'a [Option<(Vec3A, bool)>]);

/// An emission as the shapes are built: its RGB radiance and whether both sides emit.
type Emit = Option<(Vec3A, bool)>;

/// How many spheres, triangles and curve segments a geometry holds.
fn counts(g: &Geometry) -> (usize, usize, usize) {
    (g.spheres.len(), g.triangles.len(), g.curves.len())
}

/// Whether the shape's material is an `interface`, which only bounds media.
fn is_interface(file: &SceneFile, shape: &ShapeDesc) -> bool {
    matches!(
        file.materials.get(shape.material()),
        Some(crate::format::MaterialDesc::Interface {})
    )
}

/// A transform's parts as a shape gives them.
type Xf = (Option<Scale>, Option<V3>, Option<V3>);

impl Builder<'_> {
    pub(super) fn shapes_and_lights(
        &mut self,
        file: &SceneFile,
        eye: DVec3,
        (names, emission): MaterialNames,
        textures: &super::materials::Textures,
        media: &super::media::MediumNames,
    ) -> Result<(Geometry, Vec<Light>, LightSpectra), SceneError> {
        let mut out = Built::default();
        for (i, shape) in file.shapes.iter().enumerate() {
            let base = vec![Seg::from("shapes"), Seg::Index(i)];
            let interface = is_interface(file, shape);
            if interface && media.is_empty() {
                // It bounds no media: nothing to see or to cross.
                continue;
            }
            let (mut mid, emit, spectrum) = self.shape_material(&base, shape, names, emission)?;
            if interface {
                if emit.is_some() {
                    return Err(self.invalid(
                        &[&base[..], p!["emission"]].concat(),
                        "a shape of an `interface` material has no surface to emit light",
                    ));
                }
                mid = rackfocus_core::geometry::INTERFACE_MATERIAL;
            }
            let s = Shaped {
                base,
                eye,
                mid,
                emit,
            };
            let first = counts(&out.geom);
            let first_light = out.lights.len();
            self.add_shape(&s, shape, &mut out)?;
            self.alpha_mask(&s, shape, textures, &mut out.geom, first)?;
            self.shape_media(&s.base, shape, media, &mut out.geom, (first.0, first.1))?;
            out.light_spectrum(first_light, spectrum);
        }
        self.objects_and_instances(file, (names, emission), textures, eye, &mut out.geom)?;
        if !out.any_normals {
            out.geom.tri_normals.clear();
        }
        if !out.any_uv {
            out.geom.tri_uvs.clear();
        }
        for (i, l) in file.lights.iter().enumerate() {
            let (light, spectrum) = self.light(i, l, eye)?;
            out.lights.push(light);
            out.light_spectrum(out.lights.len() - 1, spectrum);
        }
        Ok((out.geom, out.lights, out.spectra))
    }

    /// The objects, each built into a geometry of its own (in its own space), and the
    /// instances that place them.
    fn objects_and_instances(
        &mut self,
        file: &SceneFile,
        (names, emission): MaterialNames,
        textures: &super::materials::Textures,
        eye: DVec3,
        geom: &mut Geometry,
    ) -> Result<(), SceneError> {
        let mut index = BTreeMap::new();
        let mut triangles = geom.triangles.len();
        for (name, obj) in &file.objects {
            let mut built = Built::default();
            for (i, shape) in obj.shapes.iter().enumerate() {
                let base = vec![
                    Seg::from("objects"),
                    Seg::Key(name.clone()),
                    Seg::from("shapes"),
                    Seg::Index(i),
                ];
                if shape.medium().is_some_and(|m| *m != Default::default()) {
                    return Err(self.invalid(
                        &[&base[..], p!["medium"]].concat(),
                        "an object's shapes cannot bound media; place the shape by itself",
                    ));
                }
                if is_interface(file, shape) {
                    continue;
                }
                let (mid, emit, _) = self.shape_material(&base, shape, names, emission)?;
                // (pbrt-v4's `interface`, an emissive material of no radiance, may be.)
                if emit.is_some_and(|(r, _)| r != Vec3A::ZERO) {
                    return Err(self.invalid(
                        &[&base[..], p!["material"]].concat(),
                        "an object's shapes cannot emit light (instances carry no area \
                         lights, as in pbrt-v4); place the shape by itself",
                    ));
                }
                let s = Shaped {
                    base,
                    eye: DVec3::ZERO,
                    mid,
                    emit: None,
                };
                // Each object's triangles count once against the memory budget.
                let first = counts(&built.geom);
                let before = built.geom.triangles.len() + built.geom.curve_pieces.len();
                self.add_shape(&s, shape, &mut built)?;
                self.alpha_mask(&s, shape, textures, &mut built.geom, first)?;
                triangles += built.geom.triangles.len() + built.geom.curve_pieces.len() - before;
                self.check_triangles(&s.base, triangles, 0)?;
            }
            if !built.any_normals {
                built.geom.tri_normals.clear();
            }
            if !built.any_uv {
                built.geom.tri_uvs.clear();
            }
            built.geom.build();
            index.insert(name.as_str(), geom.objects.len() as u32);
            geom.objects.push(built.geom);
        }
        // An instance costs about as much as a triangle (a transform and a BVH node); a
        // moving one three (its motion and its end's placement besides: 768 bytes).
        let moving = file
            .instances
            .iter()
            .filter(|i| i.matrix_end.is_some())
            .count();
        let units = file.instances.len() + 2 * moving;
        self.check_triangles(p!["instances"], triangles, units)?;
        for (k, inst) in file.instances.iter().enumerate() {
            let at = |f: &'static str| vec![Seg::from("instances"), Seg::Index(k), Seg::from(f)];
            let Some(&o) = index.get(inst.object.as_str()) else {
                let known: Vec<&str> = index.keys().copied().collect();
                return Err(self.invalid(
                    &at("object"),
                    format!(
                        "no object named `{}` (defined: {})",
                        inst.object,
                        if known.is_empty() {
                            "none".to_string()
                        } else {
                            known.join(", ")
                        }
                    ),
                ));
            };
            let (m, t) = self.affine(&at("matrix"), &inst.matrix)?;
            let t = t - eye;
            let placed = match &inst.matrix_end {
                None => rackfocus_core::geometry::Instance::new(o, m, t)
                    .ok_or_else(|| self.invalid(&at("matrix"), "the matrix is singular"))?,
                Some(end) => {
                    let (m1, t1) = self.affine(&at("matrix_end"), end)?;
                    rackfocus_core::geometry::Instance::new(o, m1, t1 - eye)
                        .ok_or_else(|| self.invalid(&at("matrix_end"), "the matrix is singular"))?;
                    rackfocus_core::geometry::Instance::moving(o, m, t, m1, t1 - eye)
                        .ok_or_else(|| self.invalid(&at("matrix"), "the matrix is singular"))?
                }
            };
            geom.instances.push(placed);
        }
        Ok(())
    }

    /// An instance's `matrix` (three rows of four) as its linear part and translation.
    fn affine(
        &self,
        field: &[Seg],
        matrix: &[[f64; 4]; 3],
    ) -> Result<(glam::DMat3, DVec3), SceneError> {
        let mut rows = [[0.0f64; 4]; 3];
        for (r, row) in matrix.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                rows[r][c] = self.finite(field, *v)?;
            }
        }
        let m = glam::DMat3::from_cols_array_2d(&[
            [rows[0][0], rows[1][0], rows[2][0]],
            [rows[0][1], rows[1][1], rows[2][1]],
            [rows[0][2], rows[1][2], rows[2][2]],
        ]);
        Ok((m, DVec3::new(rows[0][3], rows[1][3], rows[2][3])))
    }

    /// One shape into `out`.
    fn add_shape(
        &mut self,
        s: &Shaped,
        shape: &ShapeDesc,
        out: &mut Built,
    ) -> Result<(), SceneError> {
        match shape {
            ShapeDesc::Sphere { center, radius, .. } => self.sphere(s, *center, *radius, out)?,
            ShapeDesc::Quad {
                origin,
                edge_u,
                edge_v,
                scale,
                rotate,
                translate,
                ..
            } => self.quad(
                s,
                [*origin, *edge_u, *edge_v],
                (*scale, *rotate, *translate),
                out,
            )?,
            ShapeDesc::Triangle {
                vertices,
                scale,
                rotate,
                translate,
                ..
            } => self.triangle(s, vertices, (*scale, *rotate, *translate), out)?,
            ShapeDesc::Mesh {
                file: mesh_file,
                smooth,
                scale,
                rotate,
                translate,
                ..
            } => self.mesh_file(s, mesh_file, *smooth, (*scale, *rotate, *translate), out)?,
            ShapeDesc::Curve {
                points,
                width,
                width0,
                width1,
                curve_type,
                normals,
                split_depth,
                scale,
                rotate,
                translate,
                ..
            } => {
                let parts = curves::CurveParts {
                    points,
                    widths: (*width, *width0, *width1),
                    kind: *curve_type,
                    normals: normals.as_deref(),
                    split_depth: *split_depth,
                };
                self.curve(s, &parts, (*scale, *rotate, *translate), out)?
            }
            ShapeDesc::TriangleMesh {
                positions,
                indices,
                uvs,
                normals,
                scale,
                rotate,
                translate,
                ..
            } => self.triangle_mesh(
                s,
                positions,
                indices,
                uvs,
                normals,
                (*scale, *rotate, *translate),
                out,
            )?,
        }
        Ok(())
    }

    /// The alpha mask of a shape whose primitives are the spheres, triangles and curves
    /// from `first` (counts before it was added) on, if it has one; a shape that emits
    /// light cannot.
    fn alpha_mask(
        &self,
        s: &Shaped,
        shape: &ShapeDesc,
        (textures, texture_names): &super::materials::Textures,
        geom: &mut Geometry,
        first: (usize, usize, usize),
    ) -> Result<(), SceneError> {
        let (value, texture) = shape.alpha();
        let value = match value {
            Some(v) => {
                let v = self.finite(&s.at("alpha"), v)?;
                if !(0.0..=1.0).contains(&v) {
                    return Err(
                        self.invalid(&s.at("alpha"), format!("must lie in [0, 1] (got {v})"))
                    );
                }
                v as f32
            }
            None => 1.0,
        };
        let texture = match texture {
            Some(_) if value != 1.0 => {
                return Err(self.invalid(
                    &s.at("alpha_texture"),
                    "give alpha or alpha_texture, not both",
                ))
            }
            Some(t) => {
                let k = self.texture_index(&s.at("alpha_texture"), t, texture_names)?;
                Some(textures[k as usize].clone())
            }
            None => None,
        };
        if value == 1.0 && texture.is_none() {
            return Ok(());
        }
        if s.emit.is_some_and(|(r, _)| r != Vec3A::ZERO) {
            let field = if texture.is_some() {
                "alpha_texture"
            } else {
                "alpha"
            };
            return Err(self.invalid(
                &s.at(field),
                "a shape that emits light cannot have an alpha mask",
            ));
        }
        let k = geom.alphas.len() as u32;
        geom.alphas.push(AlphaMask { value, texture });
        // Shapes before this one without a mask read NO_ALPHA.
        let (spheres, triangles, curves) = counts(geom);
        geom.sphere_alpha.resize(first.0, NO_ALPHA);
        geom.sphere_alpha.resize(spheres, k);
        geom.tri_alpha.resize(first.1, NO_ALPHA);
        geom.tri_alpha.resize(triangles, k);
        geom.curve_alpha.resize(first.2, NO_ALPHA);
        geom.curve_alpha.resize(curves, k);
        Ok(())
    }

    /// A shape's material index and emission (its own, else its material's), and its own
    /// emission's spectrum.
    fn shape_material(
        &self,
        base: &[Seg],
        shape: &ShapeDesc,
        names: &BTreeMap<String, u32>,
        emission: &[Option<(Vec3A, bool)>],
    ) -> Result<(u32, Emit, Option<Dense>), SceneError> {
        let (material_name, shape_emission, shape_two_sided) = match shape {
            ShapeDesc::Sphere {
                material,
                emission,
                emission_two_sided,
                ..
            }
            | ShapeDesc::Quad {
                material,
                emission,
                emission_two_sided,
                ..
            }
            | ShapeDesc::Triangle {
                material,
                emission,
                emission_two_sided,
                ..
            }
            | ShapeDesc::Mesh {
                material,
                emission,
                emission_two_sided,
                ..
            }
            | ShapeDesc::TriangleMesh {
                material,
                emission,
                emission_two_sided,
                ..
            } => (material, emission, *emission_two_sided),
            ShapeDesc::Curve { material, .. } => (material, &None, false),
        };
        let Some(&mid) = names.get(material_name) else {
            let known: Vec<&str> = names.keys().map(|s| s.as_str()).collect();
            return Err(self.invalid(
                &[base, p!["material"]].concat(),
                format!(
                    "no material named `{material_name}` (defined: {})",
                    if known.is_empty() {
                        "none".to_string()
                    } else {
                        known.join(", ")
                    }
                ),
            ));
        };
        Ok(match shape_emission {
            Some(e) => {
                let (rgb, spectrum) = self.emission(&[base, p!["emission"]].concat(), e)?;
                (mid, Some((rgb, shape_two_sided)), spectrum)
            }
            None => (mid, emission[mid as usize], None),
        })
    }

    /// An emission at `path`: its RGB and, for a spectrum, the spectrum the spectral mode
    /// uses, scaled per unit luminance of that RGB (see `Lights::with_spectra`).
    pub(super) fn emission(
        &self,
        path: &[Seg],
        e: &Emission,
    ) -> Result<(Vec3A, Option<Dense>), SceneError> {
        let s = match e {
            Emission::Rgb(c) => return Ok((self.colour(path, *c, None)?, None)),
            Emission::Spectrum(s) => s,
        };
        let at = |f: &'static str| [path, p![f]].concat();
        let lum = self.finite(&at("luminance"), s.luminance)?;
        if lum < 0.0 {
            return Err(self.invalid(&at("luminance"), format!("must be >= 0 (got {lum})")));
        }
        let (rgb, dense) = match (s.blackbody, &s.spectrum) {
            (Some(t), None) => {
                let t = self.finite(&at("blackbody"), t)?;
                if !(1.0..=1e6).contains(&t) {
                    return Err(self.invalid(
                        &at("blackbody"),
                        format!("a temperature in kelvin in [1, 1e6] (got {t})"),
                    ));
                }
                let d = Dense::from_fn(|l| rackfocus_core::spectrum::planck(l, t));
                (crate::pbrt::spectrum::blackbody_rgb(t), d)
            }
            (None, Some(pairs)) => {
                // pbrt-v4's light spectra are 0 beyond their wavelengths.
                let d = self.sampled_spectrum(&at("spectrum"), pairs, false, Beyond::Zero)?;
                let pairs: Vec<(f64, f64)> = pairs.iter().map(|p| (p[0], p[1])).collect();
                (crate::pbrt::spectrum::emission_rgb(&pairs), d)
            }
            _ => {
                return Err(self.invalid(path, "give `blackbody` or `spectrum`, one of them"));
            }
        };
        let y = dense.luminance();
        if !(y > 0.0 && y.is_finite()) {
            return Err(self.invalid(
                path,
                "the spectrum gives no light between 360 and 830 nm (its luminance is 0)",
            ));
        }
        let rgb = self.colour(path, rgb.map(|v| v * lum), None)?;
        let per = rackfocus_core::math::luminance(rgb) as f64;
        // A light too dim for its RGB to have a luminance is black in both modes.
        let k = if per > 0.0 { lum / (y * per) } else { 0.0 };
        Ok((rgb, Some(dense.scaled(k))))
    }

    fn sphere(
        &self,
        s: &Shaped,
        center: [f64; 3],
        radius: f64,
        out: &mut Built,
    ) -> Result<(), SceneError> {
        let c = self.vec3(&s.at("center"), center)?;
        let r = self.finite(&s.at("radius"), radius)?;
        if r <= 0.0 {
            return Err(self.invalid(&s.at("radius"), format!("must be > 0 (got {r})")));
        }
        let idx = out.geom.spheres.len() as u32;
        out.geom.spheres.push(Sphere {
            center: s.rel(c),
            radius: r as f32,
        });
        let light = match s.emit {
            Some((radiance, _)) => {
                out.lights.push(Light::Sphere {
                    index: idx,
                    radiance,
                });
                (out.lights.len() - 1) as u32
            }
            None => NO_LIGHT,
        };
        out.geom.sphere_info.push(PrimInfo {
            material: s.mid,
            light,
        });
        Ok(())
    }

    fn quad(
        &self,
        s: &Shaped,
        [origin, edge_u, edge_v]: [[f64; 3]; 3],
        (scale, rotate, translate): Xf,
        out: &mut Built,
    ) -> Result<(), SceneError> {
        let xf = self.transform(&s.base, scale, rotate, translate)?;
        let o = self.vec3(&s.at("origin"), origin)?;
        let u = self.vec3(&s.at("edge_u"), edge_u)?;
        let v = self.vec3(&s.at("edge_v"), edge_v)?;
        let c = [o, o + u, o + u + v, o + v].map(|p| s.rel(xf.transform_point3(p)));
        // (s, t) of `origin + s edge_u + t edge_v` are the quad's (u, v).
        let st = [Vec2::ZERO, Vec2::X, Vec2::ONE, Vec2::Y];
        for k in [[0, 1, 2], [0, 2, 3]] {
            push_triangle(
                &mut out.geom,
                &mut out.lights,
                Triangle { p: k.map(|i| c[i]) },
                None,
                Some(k.map(|i| st[i])),
                s.mid,
                s.emit,
            );
        }
        out.any_uv = true;
        Ok(())
    }

    fn triangle(
        &self,
        s: &Shaped,
        vertices: &[[f64; 3]; 3],
        (scale, rotate, translate): Xf,
        out: &mut Built,
    ) -> Result<(), SceneError> {
        let xf = self.transform(&s.base, scale, rotate, translate)?;
        let mut t = [Vec3A::ZERO; 3];
        for (k, v) in vertices.iter().enumerate() {
            t[k] = s.rel(xf.transform_point3(self.vec3(&s.at("vertices"), *v)?));
        }
        push_triangle(
            &mut out.geom,
            &mut out.lights,
            Triangle { p: t },
            None,
            None,
            s.mid,
            s.emit,
        );
        Ok(())
    }

    fn mesh_file(
        &mut self,
        s: &Shaped,
        mesh_file: &str,
        smooth: bool,
        (scale, rotate, translate): Xf,
        out: &mut Built,
    ) -> Result<(), SceneError> {
        let xf = self.transform(&s.base, scale, rotate, translate)?;
        let bytes = self.read_file(&s.at("file"), mesh_file, "mesh")?;
        let shown = self.base.join(mesh_file);
        let mesh = mesh::load_mesh(&shown, &bytes)?;
        self.check_triangles(&s.at("file"), out.geom.triangles.len(), mesh.indices.len())?;
        let pts: Vec<Vec3A> = mesh
            .positions
            .iter()
            .map(|&p| s.rel(xf.transform_point3(p)))
            .collect();
        let nxf = xf.inverse().transpose();
        let normals: Option<Vec<Vec3A>> = if smooth {
            mesh.normals.as_ref().map(|ns| {
                ns.iter()
                    .map(|&n| nxf.transform_vector3(n).normalize_or_zero().as_vec3a())
                    .collect()
            })
        } else {
            None
        };
        out.any_normals |= normals.is_some();
        if mesh.uvs.is_some() {
            out.any_uv = true;
        }
        let uv_of = |tri: &[u32; 3]| {
            mesh.uvs.as_ref().map(|uv| {
                tri.map(|k| Vec2::new(uv[k as usize][0] as f32, uv[k as usize][1] as f32))
            })
        };
        for tri in &mesh.indices {
            let t = Triangle {
                p: tri.map(|k| pts[k as usize]),
            };
            let n = normals.as_ref().map(|ns| tri.map(|k| ns[k as usize]));
            push_triangle(
                &mut out.geom,
                &mut out.lights,
                t,
                n,
                uv_of(tri),
                s.mid,
                s.emit,
            );
        }
        Ok(())
    }

    #[allow(clippy::too_many_arguments)]
    fn triangle_mesh(
        &self,
        s: &Shaped,
        positions: &[[f64; 3]],
        indices: &[[u32; 3]],
        uvs: &Option<Vec<[f64; 2]>>,
        normals: &Option<Vec<[f64; 3]>>,
        (scale, rotate, translate): Xf,
        out: &mut Built,
    ) -> Result<(), SceneError> {
        self.check_triangles(&s.at("indices"), out.geom.triangles.len(), indices.len())?;
        let xf = self.transform(&s.base, scale, rotate, translate)?;
        let mut pts = Vec::with_capacity(positions.len());
        for p in positions {
            pts.push(s.rel(xf.transform_point3(self.vec3(&s.at("positions"), *p)?)));
        }
        let n = pts.len() as u32;
        if indices.is_empty() {
            return Err(self.invalid(&s.at("indices"), "the mesh has no triangles"));
        }
        if let Some(t) = indices.iter().find(|t| t.iter().any(|&k| k >= n)) {
            return Err(self.invalid(
                &s.at("indices"),
                format!("triangle {t:?} refers to a vertex beyond the {n} positions"),
            ));
        }
        let nxf = xf.inverse().transpose();
        let ns: Option<Vec<Vec3A>> = match normals {
            Some(ns) if ns.len() != positions.len() => {
                return Err(self.invalid(
                    &s.at("normals"),
                    format!("{} normals for {} positions", ns.len(), positions.len()),
                ))
            }
            Some(ns) => {
                let mut out = Vec::with_capacity(ns.len());
                for v in ns {
                    out.push(
                        nxf.transform_vector3(self.vec3(&s.at("normals"), *v)?)
                            .normalize_or_zero()
                            .as_vec3a(),
                    );
                }
                Some(out)
            }
            None => None,
        };
        out.any_normals |= ns.is_some();
        if let Some(uv) = uvs {
            if uv.len() != positions.len() {
                return Err(self.invalid(
                    &s.at("uvs"),
                    format!("{} uvs for {} positions", uv.len(), positions.len()),
                ));
            }
            if uv.iter().flatten().any(|v| !v.is_finite()) {
                return Err(self.invalid(&s.at("uvs"), "every uv must be finite"));
            }
            out.any_uv = true;
        }
        let uv_of = |tri: &[u32; 3]| {
            uvs.as_ref().map(|uv| {
                tri.map(|k| Vec2::new(uv[k as usize][0] as f32, uv[k as usize][1] as f32))
            })
        };
        for tri in indices {
            let t = Triangle {
                p: tri.map(|k| pts[k as usize]),
            };
            let nn = ns.as_ref().map(|ns| tri.map(|k| ns[k as usize]));
            push_triangle(
                &mut out.geom,
                &mut out.lights,
                t,
                nn,
                uv_of(tri),
                s.mid,
                s.emit,
            );
        }
        Ok(())
    }

    /// A light of `[[lights]]`, relative to the eye, and its emission spectrum.
    fn light(
        &self,
        i: usize,
        l: &LightDesc,
        eye: DVec3,
    ) -> Result<(Light, Option<Dense>), SceneError> {
        let rel = |p: DVec3| (p - eye).as_vec3a();
        let spectrum;
        let light = match l {
            LightDesc::Point {
                position,
                intensity,
            } => {
                let p = self.vec3(p!["lights", Seg::Index(i), "position"], *position)?;
                let (c, sd) = self.emission(p!["lights", Seg::Index(i), "intensity"], intensity)?;
                spectrum = sd;
                Light::Point {
                    position: rel(p),
                    intensity: c,
                }
            }
            LightDesc::Spot {
                position,
                target,
                intensity,
                cone_angle,
                cone_delta,
            } => {
                let at = |f: &'static str| -> Vec<Seg> {
                    vec![Seg::from("lights"), Seg::Index(i), Seg::from(f)]
                };
                let p = self.vec3(&at("position"), *position)?;
                let t = self.vec3(&at("target"), *target)?;
                if (t - p).length() == 0.0 {
                    return Err(self.invalid(&at("target"), "target equals position"));
                }
                let (c, sd) = self.emission(&at("intensity"), intensity)?;
                spectrum = sd;
                let angle = self.finite(&at("cone_angle"), *cone_angle)?;
                let delta = self.finite(&at("cone_delta"), *cone_delta)?;
                if !(angle > 0.0 && angle <= 180.0) {
                    return Err(self.invalid(
                        &at("cone_angle"),
                        format!("must lie in (0, 180] degrees (got {angle})"),
                    ));
                }
                if !(0.0..=angle).contains(&delta) {
                    return Err(self.invalid(
                        &at("cone_delta"),
                        format!("must lie in [0, cone_angle] (got {delta})"),
                    ));
                }
                Light::Spot {
                    position: rel(p),
                    direction: (t - p).normalize().as_vec3a(),
                    intensity: c,
                    cos_total: rackfocus_core::math::f64::cos(angle.to_radians()) as f32,
                    cos_falloff_start: rackfocus_core::math::f64::cos((angle - delta).to_radians())
                        as f32,
                }
            }
            LightDesc::Distant {
                direction,
                irradiance,
            } => {
                let at = |f: &'static str| -> Vec<Seg> {
                    vec![Seg::from("lights"), Seg::Index(i), Seg::from(f)]
                };
                let d = self.vec3(&at("direction"), *direction)?;
                if d.length() == 0.0 {
                    return Err(self.invalid(&at("direction"), "must not be zero"));
                }
                let (e, sd) = self.emission(&at("irradiance"), irradiance)?;
                spectrum = sd;
                Light::Distant {
                    direction: d.normalize().as_vec3a(),
                    irradiance: e,
                }
            }
        };
        Ok((light, spectrum))
    }
}

pub(super) fn push_triangle(
    geom: &mut Geometry,
    lights: &mut Vec<Light>,
    t: Triangle,
    normals: Option<[Vec3A; 3]>,
    uv: Option<[Vec2; 3]>,
    material: u32,
    emit: Option<(Vec3A, bool)>,
) {
    let idx = geom.triangles.len() as u32;
    geom.triangles.push(t);
    geom.tri_normals.push(normals);
    geom.tri_uvs
        .push(uv.unwrap_or([Vec2::ZERO, Vec2::X, Vec2::ONE]));
    let light = match emit {
        Some((radiance, two_sided)) if t.area() > 0.0 => {
            lights.push(Light::Triangle {
                index: idx,
                radiance,
                two_sided,
            });
            (lights.len() - 1) as u32
        }
        _ => NO_LIGHT,
    };
    geom.tri_info.push(PrimInfo { material, light });
}
