//! `torch.save` files that hold one array (SPEC §1.1: the 3DMatch `.pth` fragments are pickled numpy
//! arrays). Both containers are read: the legacy stream (five consecutive pickles: magic number,
//! protocol, sys info, the object, storage keys) and the zip archive (`<name>/data.pkl` plus
//! `<name>/data/<key>` storages), the latter also for a plain `torch.Tensor`.

use crate::error::FormatError;
use crate::npy::{DType, Kind, NdArray};
use crate::pickle::{parse_pickle, Value};
use std::io::Read;

/// torch's legacy magic number 0x1950a86a20f9469cfc6c as pickled (LONG1, little-endian).
const LEGACY_MAGIC: [u8; 10] = [0x6c, 0xfc, 0x9c, 0x46, 0xf9, 0x20, 0x6a, 0xa8, 0x50, 0x19];

/// Whether the bytes look like a torch.save file (zip archive or legacy pickle stream).
pub fn looks_like_torch(bytes: &[u8]) -> bool {
    bytes.starts_with(b"PK\x03\x04") || (bytes.len() > 2 && bytes[0] == 0x80 && bytes[1] <= 5)
}

/// Parses a torch.save file and returns the single array it holds.
pub fn parse_torch_array(bytes: &[u8]) -> Result<NdArray, FormatError> {
    if bytes.is_empty() {
        return Err(FormatError::Empty);
    }
    if bytes.starts_with(b"PK\x03\x04") {
        return parse_zip(bytes);
    }
    let (first, mut pos) = parse_pickle(bytes)?;
    let is_magic = match &first {
        Value::BigInt(b) => b.as_slice() == LEGACY_MAGIC,
        _ => false,
    };
    if !is_magic {
        // A plain pickle of an array (pickle.dump) is accepted too.
        return array_in(&first, &mut |_| Err(FormatError::Unsupported("tensor storages in a plain pickle".into())));
    }
    let next = |pos: &mut usize| -> Result<Value, FormatError> {
        let (v, n) = parse_pickle(&bytes[*pos..])?;
        *pos += n;
        Ok(v)
    };
    let _protocol = next(&mut pos)?;
    let _sys_info = next(&mut pos)?;
    let obj = next(&mut pos)?;
    array_in(&obj, &mut |_| {
        Err(FormatError::Unsupported(
            "tensors in the legacy (pre-1.6) torch format; re-save with a current torch or as .npy".into(),
        ))
    })
}

fn parse_zip(bytes: &[u8]) -> Result<NdArray, FormatError> {
    let mut zip = zip::ZipArchive::new(std::io::Cursor::new(bytes))
        .map_err(|e| FormatError::Invalid(format!("torch zip archive: {e}")))?;
    let pkl_name = zip
        .file_names()
        .find(|n| n.ends_with("data.pkl"))
        .map(str::to_string)
        .ok_or_else(|| FormatError::Invalid("torch zip archive without data.pkl".into()))?;
    let prefix = pkl_name.trim_end_matches("data.pkl").to_string();
    let mut read_entry = |name: &str| -> Result<Vec<u8>, FormatError> {
        let mut f = zip.by_name(name).map_err(|e| FormatError::Invalid(format!("torch zip entry {name}: {e}")))?;
        let mut out = Vec::new();
        f.read_to_end(&mut out).map_err(|e| FormatError::Invalid(format!("torch zip entry {name}: {e}")))?;
        Ok(out)
    };
    let pkl = read_entry(&pkl_name)?;
    let (obj, _) = parse_pickle(&pkl)?;
    array_in(&obj, &mut |key| read_entry(&format!("{prefix}data/{key}")))
}

/// Finds the array in `obj`: an ndarray, a tensor, or a dict holding exactly one of them (or one
/// under a conventional key).
fn array_in(
    obj: &Value,
    storage: &mut dyn FnMut(&str) -> Result<Vec<u8>, FormatError>,
) -> Result<NdArray, FormatError> {
    if let Ok(a) = obj.to_ndarray() {
        return Ok(a);
    }
    if obj.is_call_of("torch._utils", "_rebuild_tensor_v2") || obj.is_call_of("torch._utils", "_rebuild_tensor") {
        return rebuild_tensor(obj, storage);
    }
    if let Value::Dict(d) = obj {
        for key in ["points", "xyz", "pcd", "coords", "point_cloud"] {
            if let Some(v) = obj.get(key) {
                return array_in(v, storage);
            }
        }
        let arrays: Vec<&Value> = d.iter().map(|(_, v)| v).filter(|v| matches!(v, Value::Object { .. })).collect();
        if arrays.len() == 1 {
            return array_in(arrays[0], storage);
        }
    }
    Err(FormatError::Unsupported(
        "the pickle does not hold a single numpy array or tensor (expected torch.save(array))".into(),
    ))
}

fn rebuild_tensor(
    obj: &Value,
    storage: &mut dyn FnMut(&str) -> Result<Vec<u8>, FormatError>,
) -> Result<NdArray, FormatError> {
    let Value::Object { args, .. } = obj else { unreachable!() };
    let Value::Tuple(a) = args.as_ref() else {
        return Err(FormatError::Invalid("tensor arguments".into()));
    };
    let bad = || FormatError::Invalid("malformed torch tensor record".into());
    let Some(Value::PersId(pid)) = a.first() else {
        return Err(bad());
    };
    let Value::Tuple(p) = pid.as_ref() else {
        return Err(bad());
    };
    // ('storage', torch.FloatStorage, key, location, numel)
    let (Some(Value::Global { name: stype, .. }), Some(key)) = (p.get(1), p.get(2)) else {
        return Err(bad());
    };
    let key = match key {
        Value::Str(s) => s.clone(),
        Value::Int(i) => i.to_string(),
        _ => return Err(bad()),
    };
    let dtype = match stype.as_str() {
        "FloatStorage" => DType { kind: Kind::Float, size: 4, big_endian: false },
        "DoubleStorage" => DType { kind: Kind::Float, size: 8, big_endian: false },
        "LongStorage" => DType { kind: Kind::Int, size: 8, big_endian: false },
        "IntStorage" => DType { kind: Kind::Int, size: 4, big_endian: false },
        other => return Err(FormatError::Unsupported(format!("tensor storage type {other}"))),
    };
    let offset = a.get(1).and_then(Value::as_i64).ok_or_else(bad)? as usize;
    let dims = |v: Option<&Value>| -> Result<Vec<usize>, FormatError> {
        match v {
            Some(Value::Tuple(t)) => t.iter().map(|d| d.as_i64().map(|d| d as usize).ok_or_else(bad)).collect(),
            _ => Err(bad()),
        }
    };
    let shape = dims(a.get(2))?;
    let stride = dims(a.get(3))?;
    let raw = storage(&key)?;
    let numel: usize = shape.iter().product();
    let es = dtype.size;
    let mut data = Vec::with_capacity(numel * es);
    for flat in 0..numel {
        let mut rem = flat;
        let mut pos = offset;
        for d in (0..shape.len()).rev() {
            pos += (rem % shape[d]) * stride[d];
            rem /= shape[d];
        }
        let s = raw
            .get(pos * es..(pos + 1) * es)
            .ok_or_else(|| FormatError::truncated("tensor storage", (pos + 1) * es, raw.len()))?;
        data.extend_from_slice(s);
    }
    NdArray::new(dtype, shape, false, data)
}
