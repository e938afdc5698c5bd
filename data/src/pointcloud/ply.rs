//! The PLY reader: ascii and binary (little and big endian) vertex elements, other elements and
//! list properties skipped, every failure naming the file.

use super::*;

enum Property {
    Scalar(String, Scalar),
    List(Scalar, Scalar),
}

struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

fn scalar(path: &Path, line: usize, name: &str) -> Result<Scalar> {
    Ok(match name {
        "char" | "int8" => Scalar::I8,
        "uchar" | "uint8" => Scalar::U8,
        "short" | "int16" => Scalar::I16,
        "ushort" | "uint16" => Scalar::U16,
        "int" | "int32" => Scalar::I32,
        "uint" | "uint32" => Scalar::U32,
        "float" | "float32" => Scalar::F32,
        "double" | "float64" => Scalar::F64,
        _ => {
            return Err(DataError::parse(
                path,
                line,
                format!("unknown PLY property type `{name}`"),
            ))
        }
    })
}

pub(super) fn parse(path: &Path, bytes: &[u8]) -> Result<PointCloud> {
    if !bytes.starts_with(b"ply") {
        return Err(DataError::invalid(path, "not a PLY file (no `ply` magic)"));
    }
    let (lines, data_start) = split_header(path, bytes, |l| l == "end_header")?;
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    for (i, line) in lines.iter().enumerate().skip(1) {
        let line_no = i + 1;
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            [] | ["end_header"] => {}
            ["comment", ..] | ["obj_info", ..] => {}
            ["format", f, _version] => format = Some(f.to_string()),
            ["element", name, count] => elements.push(Element {
                name: name.to_string(),
                count: count.parse().map_err(|_| {
                    DataError::parse(path, line_no, format!("bad element count `{count}`"))
                })?,
                properties: Vec::new(),
            }),
            ["property", "list", count_ty, item_ty, _name] => {
                let el = elements.last_mut().ok_or_else(|| {
                    DataError::parse(path, line_no, "property before any element")
                })?;
                el.properties.push(Property::List(
                    scalar(path, line_no, count_ty)?,
                    scalar(path, line_no, item_ty)?,
                ));
            }
            ["property", ty, name] => {
                let s = scalar(path, line_no, ty)?;
                let el = elements.last_mut().ok_or_else(|| {
                    DataError::parse(path, line_no, "property before any element")
                })?;
                el.properties.push(Property::Scalar(name.to_string(), s));
            }
            _ => {
                return Err(DataError::parse(
                    path,
                    line_no,
                    format!("cannot read header line `{line}`"),
                ))
            }
        }
    }
    let little_endian = match format.as_deref() {
        Some("ascii") => None,
        Some("binary_little_endian") => Some(true),
        Some("binary_big_endian") => Some(false),
        Some(other) => {
            return Err(DataError::invalid(
                path,
                format!("unknown PLY format `{other}`"),
            ))
        }
        None => return Err(DataError::invalid(path, "PLY header has no format line")),
    };
    let vertex_index = elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| DataError::invalid(path, "PLY file has no vertex element"))?;
    let body = &bytes[data_start..];
    match little_endian {
        None => read_ascii(path, body, &elements, vertex_index, lines.len()),
        Some(le) => read_binary(path, body, &elements, vertex_index, le),
    }
}

/// Column of each named vertex property (ascii) or byte offset (binary; lists not allowed).
fn vertex_columns(props: &[Property]) -> Vec<(String, usize)> {
    props
        .iter()
        .enumerate()
        .filter_map(|(i, p)| match p {
            Property::Scalar(name, _) => Some((name.clone(), i)),
            Property::List(..) => None,
        })
        .collect()
}

fn read_ascii(
    path: &Path,
    body: &[u8],
    elements: &[Element],
    vertex_index: usize,
    header_lines: usize,
) -> Result<PointCloud> {
    let text = std::str::from_utf8(body)
        .map_err(|_| DataError::invalid(path, "ascii data is not text"))?;
    // One element instance per line; skip the instances of elements before the vertices.
    let skip = elements[..vertex_index]
        .iter()
        .try_fold(0usize, |sum, e| sum.checked_add(e.count))
        .ok_or_else(|| DataError::invalid(path, "element counts overflow"))?;
    let vertex = &elements[vertex_index];
    let cols = find_xyz(path, &vertex_columns(&vertex.properties))?;
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .skip(skip);
    // A vertex takes at least one line of two bytes, so the text bounds the count however
    // many vertices the header claims.
    let mut points = Vec::with_capacity(vertex.count.min(text.len() / 2 + 1));
    for k in 0..vertex.count {
        let (i, line) = lines.next().ok_or_else(|| {
            DataError::invalid(
                path,
                format!("header claims {} vertices, file holds {k}", vertex.count),
            )
        })?;
        let line_no = header_lines + i + 1;
        let values: Vec<&str> = line.split_whitespace().collect();
        if values.len() < vertex.properties.len() {
            return Err(DataError::parse(
                path,
                line_no,
                format!(
                    "{} values, the header declares {}",
                    values.len(),
                    vertex.properties.len()
                ),
            ));
        }
        let get = |c: usize| parse_number(path, line_no, values[c]);
        points.push([
            get(cols.x)? as f32,
            get(cols.y)? as f32,
            get(cols.z)? as f32,
            match cols.intensity {
                Some(c) => get(c)? as f32,
                None => 0.0,
            },
        ]);
    }
    Ok(PointCloud { points })
}

fn read_binary(
    path: &Path,
    body: &[u8],
    elements: &[Element],
    vertex_index: usize,
    le: bool,
) -> Result<PointCloud> {
    let truncated = || DataError::invalid(path, "binary data is truncated");
    let mut pos = 0usize;
    let take = |pos: &mut usize, n: usize| -> Result<&[u8]> {
        let end = pos.checked_add(n).ok_or_else(truncated)?;
        let s = body.get(*pos..end).ok_or_else(truncated)?;
        *pos = end;
        Ok(s)
    };
    // Walk past the elements before the vertices; list properties make their size variable.
    // Every instance of an element with properties takes at least a byte, so the walk ends
    // with the data; one without properties takes none and has nothing to walk.
    for el in elements[..vertex_index]
        .iter()
        .filter(|e| !e.properties.is_empty())
    {
        for _ in 0..el.count {
            for p in &el.properties {
                match p {
                    Property::Scalar(_, s) => {
                        take(&mut pos, s.size())?;
                    }
                    Property::List(count_ty, item_ty) => {
                        let n = count_ty.read(take(&mut pos, count_ty.size())?, le);
                        if !(n >= 0.0 && n.fract() == 0.0) {
                            return Err(DataError::invalid(
                                path,
                                format!("list of {n} items in element `{}`", el.name),
                            ));
                        }
                        // Saturating: a count beyond the data fails as truncated.
                        take(&mut pos, (n as usize).saturating_mul(item_ty.size()))?;
                    }
                }
            }
        }
    }
    let vertex = &elements[vertex_index];
    let mut offsets = Vec::new();
    let mut record = 0;
    for p in &vertex.properties {
        match p {
            Property::Scalar(name, s) => {
                offsets.push((name.clone(), (record, *s)));
                record += s.size();
            }
            Property::List(..) => {
                return Err(DataError::invalid(
                    path,
                    "vertex element with a list property is not supported",
                ))
            }
        }
    }
    let f = find_xyz(path, &offsets)?;
    let present = body.len() - pos.min(body.len());
    let data = vertex
        .count
        .checked_mul(record)
        .and_then(|need| body.get(pos..pos.checked_add(need)?))
        .ok_or_else(|| {
            DataError::invalid(
                path,
                format!(
                    "binary data is truncated: header claims {} vertices of {record} bytes, file holds {}",
                    vertex.count,
                    present / record
                ),
            )
        })?;
    let get = |rec: &[u8], (off, s): (usize, Scalar)| s.read(&rec[off..], le) as f32;
    let points = data
        .chunks_exact(record.max(1))
        .map(|rec| {
            [
                get(rec, f.x),
                get(rec, f.y),
                get(rec, f.z),
                f.intensity.map_or(0.0, |i| get(rec, i)),
            ]
        })
        .collect();
    Ok(PointCloud { points })
}
