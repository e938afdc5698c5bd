//! The PCD reader: ascii, binary and binary_compressed (LZF) data, x/y/z and intensity fields
//! of any scalar type, every failure naming the file.

use super::*;

struct Field {
    name: String,
    scalar: Scalar,
    count: usize,
    offset: usize,
}

fn scalar(path: &Path, line: usize, ty: &str, size: &str) -> Result<Scalar> {
    Ok(match (ty, size) {
        ("F", "4") => Scalar::F32,
        ("F", "8") => Scalar::F64,
        ("I", "1") => Scalar::I8,
        ("I", "2") => Scalar::I16,
        ("I", "4") => Scalar::I32,
        ("I", "8") => Scalar::I64,
        ("U", "1") => Scalar::U8,
        ("U", "2") => Scalar::U16,
        ("U", "4") => Scalar::U32,
        ("U", "8") => Scalar::U64,
        _ => {
            return Err(DataError::parse(
                path,
                line,
                format!("unsupported field type {ty} of size {size}"),
            ))
        }
    })
}

pub(super) fn parse(path: &Path, bytes: &[u8]) -> Result<PointCloud> {
    let (lines, data_start) = split_header(path, bytes, |l| l.starts_with("DATA"))?;
    let mut names = Vec::new();
    let mut sizes = Vec::new();
    let mut types = Vec::new();
    let mut counts = Vec::new();
    let mut points: Option<usize> = None;
    let mut width: Option<usize> = None;
    let mut height: Option<usize> = None;
    let mut data = "";
    for (i, line) in lines.iter().enumerate() {
        let line_no = i + 1;
        let mut words = line.split_whitespace();
        let Some(key) = words.next() else { continue };
        let rest: Vec<&str> = words.collect();
        match key {
            k if k.starts_with('#') => {}
            "VERSION" | "VIEWPOINT" => {}
            "WIDTH" | "HEIGHT" => {
                let v = rest.first().copied().unwrap_or("");
                let v =
                    Some(v.parse().map_err(|_| {
                        DataError::parse(path, line_no, format!("bad {key} `{v}`"))
                    })?);
                if key == "WIDTH" {
                    width = v
                } else {
                    height = v
                }
            }
            "FIELDS" => names = rest.iter().map(|s| s.to_string()).collect(),
            "SIZE" => sizes = rest.iter().map(|s| s.to_string()).collect(),
            "TYPE" => types = rest.iter().map(|s| s.to_string()).collect(),
            "COUNT" => {
                counts = rest
                    .iter()
                    .map(|s| match s.parse::<usize>() {
                        Ok(c) if c > 0 => Ok(c),
                        _ => Err(DataError::parse(path, line_no, format!("bad COUNT `{s}`"))),
                    })
                    .collect::<Result<_>>()?
            }
            "POINTS" => {
                let n = rest.first().copied().unwrap_or("");
                points =
                    Some(n.parse().map_err(|_| {
                        DataError::parse(path, line_no, format!("bad POINTS `{n}`"))
                    })?)
            }
            "DATA" => data = rest.first().copied().unwrap_or(""),
            other => {
                return Err(DataError::parse(
                    path,
                    line_no,
                    format!("unknown PCD header key `{other}`"),
                ))
            }
        }
    }
    if counts.is_empty() {
        counts = vec![1; names.len()];
    }
    if names.is_empty()
        || sizes.len() != names.len()
        || types.len() != names.len()
        || counts.len() != names.len()
    {
        return Err(DataError::invalid(
            path,
            "FIELDS, SIZE, TYPE and COUNT must name the same number of fields",
        ));
    }
    // Every count in the header is checked arithmetic: a hostile header must not overflow.
    let overflow = |what: &str| DataError::invalid(path, format!("header sizes overflow ({what})"));
    let organised = match (width, height) {
        (Some(w), Some(h)) => Some((
            w,
            h,
            w.checked_mul(h)
                .ok_or_else(|| overflow(&format!("WIDTH {w} x HEIGHT {h}")))?,
        )),
        _ => None,
    };
    let n = match (points, organised) {
        (Some(n), Some((w, h, wh))) if n != wh => {
            return Err(DataError::invalid(
                path,
                format!("WIDTH {w} x HEIGHT {h} = {wh} points, but POINTS says {n}"),
            ))
        }
        (Some(n), _) => n,
        (None, Some((_, _, wh))) => wh,
        (None, None) => return Err(DataError::invalid(path, "header has no POINTS line")),
    };
    let mut fields = Vec::new();
    let mut offset = 0usize;
    for i in 0..names.len() {
        let s = scalar(path, 0, &types[i], &sizes[i])?;
        fields.push(Field {
            name: names[i].clone(),
            scalar: s,
            count: counts[i],
            offset,
        });
        offset = s
            .size()
            .checked_mul(counts[i])
            .and_then(|b| offset.checked_add(b))
            .ok_or_else(|| overflow("record size"))?;
    }
    let record = offset;
    // Column index of each field's first value in an ascii line.
    let mut column = 0usize;
    let mut columns = Vec::new();
    for f in &fields {
        columns.push((f.name.clone(), (column, f)));
        column = column
            .checked_add(f.count)
            .ok_or_else(|| overflow("values per line"))?;
    }
    // The bytes `n` records take, when that is a number at all.
    let claimed = |n: usize| {
        n.checked_mul(record).ok_or_else(|| {
            DataError::invalid(
                path,
                format!("header claims {n} points of {record} bytes, more than any file holds"),
            )
        })
    };
    let xyz = find_xyz(path, &columns)?;
    let body = &bytes[data_start..];
    let header_lines = lines.len();
    let points = match data {
        "ascii" => {
            let text = std::str::from_utf8(body)
                .map_err(|_| DataError::invalid(path, "ascii data is not text"))?;
            // A point takes at least one character and a separator per value, so the text
            // bounds the count however many points the header claims.
            let mut pts = Vec::with_capacity(n.min(body.len() / column.saturating_mul(2) + 1));
            for (i, line) in text.lines().enumerate() {
                let line_no = header_lines + i + 1;
                if line.trim().is_empty() {
                    continue;
                }
                let values: Vec<&str> = line.split_whitespace().collect();
                if values.len() != column {
                    return Err(DataError::parse(
                        path,
                        line_no,
                        format!("{} values, the header declares {column}", values.len()),
                    ));
                }
                let get = |c: usize| parse_number(path, line_no, values[c]);
                let intensity = match xyz.intensity {
                    Some((c, _)) => get(c)?,
                    None => 0.0,
                };
                pts.push([
                    get(xyz.x.0)? as f32,
                    get(xyz.y.0)? as f32,
                    get(xyz.z.0)? as f32,
                    intensity as f32,
                ]);
            }
            pts
        }
        "binary" => {
            let need = claimed(n)?;
            if body.len() < need {
                return Err(DataError::invalid(
                    path,
                    format!(
                        "binary data holds {} bytes, {n} points need {need}",
                        body.len()
                    ),
                ));
            }
            let get = |rec: &[u8], f: &Field| f.scalar.read(&rec[f.offset..], true);
            body[..need]
                .chunks_exact(record.max(1))
                .map(|rec| {
                    [
                        get(rec, xyz.x.1) as f32,
                        get(rec, xyz.y.1) as f32,
                        get(rec, xyz.z.1) as f32,
                        xyz.intensity.map_or(0.0, |(_, f)| get(rec, f) as f32),
                    ]
                })
                .collect()
        }
        "binary_compressed" => {
            let raw = decompress_lzf_block(path, body, claimed(n)?)?;
            // Compressed PCD stores each field as a column: all x, then all y, ...
            let column_start = |f: &Field| f.offset * n;
            let get = |f: &Field, i: usize| {
                let at = column_start(f) + i * f.scalar.size() * f.count;
                f.scalar.read(&raw[at..], true)
            };
            (0..n)
                .map(|i| {
                    [
                        get(xyz.x.1, i) as f32,
                        get(xyz.y.1, i) as f32,
                        get(xyz.z.1, i) as f32,
                        xyz.intensity.map_or(0.0, |(_, f)| get(f, i) as f32),
                    ]
                })
                .collect()
        }
        other => {
            return Err(DataError::invalid(
                path,
                format!("unknown DATA encoding `{other}`"),
            ))
        }
    };
    if points.len() != n {
        return Err(DataError::invalid(
            path,
            format!("header claims {n} points, file holds {}", points.len()),
        ));
    }
    Ok(PointCloud { points })
}

/// PCD's binary_compressed body: compressed size, uncompressed size (u32 LE), LZF data.
fn decompress_lzf_block(path: &Path, body: &[u8], expected: usize) -> Result<Vec<u8>> {
    if body.len() < 8 {
        return Err(DataError::invalid(path, "compressed data is truncated"));
    }
    if expected > MAX_PCD_DECOMPRESSED_BYTES {
        return Err(DataError::invalid(
            path,
            format!(
                "header claims {expected} bytes of point data, more than the limit of {MAX_PCD_DECOMPRESSED_BYTES} for compressed data (MAX_PCD_DECOMPRESSED_BYTES)"
            ),
        ));
    }
    let compressed = u32::from_le_bytes([body[0], body[1], body[2], body[3]]) as usize;
    let uncompressed = u32::from_le_bytes([body[4], body[5], body[6], body[7]]) as usize;
    if uncompressed != expected {
        return Err(DataError::invalid(
            path,
            format!("compressed data unpacks to {uncompressed} bytes, the header needs {expected}"),
        ));
    }
    let input = body.get(8..8 + compressed).ok_or_else(|| {
        DataError::invalid(
            path,
            format!(
                "compressed data is truncated: {compressed} bytes claimed, {} present",
                body.len() - 8
            ),
        )
    })?;
    if uncompressed > compressed.saturating_mul(LZF_MAX_EXPANSION) {
        return Err(DataError::invalid(
            path,
            format!(
                "{compressed} bytes of LZF data cannot unpack to the {uncompressed} bytes claimed"
            ),
        ));
    }
    lzf_decompress(input, uncompressed)
        .ok_or_else(|| DataError::invalid(path, "compressed data is corrupt (LZF)"))
}

/// LZF (liblzf) decompression: literal runs and back references.
pub(super) fn lzf_decompress(input: &[u8], out_len: usize) -> Option<Vec<u8>> {
    if out_len > input.len().saturating_mul(LZF_MAX_EXPANSION) {
        return None;
    }
    let mut out = Vec::with_capacity(out_len);
    let mut i = 0;
    while i < input.len() {
        let ctrl = input[i] as usize;
        i += 1;
        if ctrl < 32 {
            let run = ctrl + 1;
            out.extend_from_slice(input.get(i..i + run)?);
            i += run;
        } else {
            let mut len = ctrl >> 5;
            if len == 7 {
                len += *input.get(i)? as usize;
                i += 1;
            }
            let back = ((ctrl & 0x1f) << 8) + *input.get(i)? as usize + 1;
            i += 1;
            let start = out.len().checked_sub(back)?;
            for k in 0..len + 2 {
                let b = out[start + k];
                out.push(b);
            }
        }
        if out.len() > out_len {
            return None;
        }
    }
    (out.len() == out_len).then_some(out)
}
