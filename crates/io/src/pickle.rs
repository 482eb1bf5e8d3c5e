//! A minimal, safe pickle reader (protocols 0–5) for the data-only pickles of this field: numpy arrays
//! saved by `torch.save` (legacy stream and zip archive) and the 3DMatch / KITTI metadata lists of
//! dicts (SPEC §1.1, §1.2). Nothing is executed: `GLOBAL`/`REDUCE`/`BUILD` build inert [`Value::Object`]s
//! that the caller interprets (see [`Value::to_ndarray`]); only `_codecs.encode(str, "latin1")` — how
//! protocol 2 stores bytes — is evaluated.

use crate::error::FormatError;
use crate::npy::{DType, NdArray};
use std::collections::HashMap;

#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    None,
    Bool(bool),
    Int(i64),
    /// An integer that does not fit i64 (little-endian two's complement bytes).
    BigInt(Vec<u8>),
    Float(f64),
    Str(String),
    Bytes(Vec<u8>),
    List(Vec<Value>),
    Tuple(Vec<Value>),
    Dict(Vec<(Value, Value)>),
    Global {
        module: String,
        name: String,
    },
    /// `callable(*args)` with the state given to `BUILD`, if any.
    Object {
        callable: Box<Value>,
        args: Box<Value>,
        state: Option<Box<Value>>,
    },
    /// A persistent id (torch zip archives refer to tensor storages this way).
    PersId(Box<Value>),
}

enum Item {
    Mark,
    V(Value),
}

/// Parses one pickle starting at `bytes[0]`; returns the value and the number of bytes consumed.
pub fn parse_pickle(bytes: &[u8]) -> Result<(Value, usize), FormatError> {
    Machine { b: bytes, pos: 0, stack: Vec::new(), memo: HashMap::new() }.run()
}

struct Machine<'a> {
    b: &'a [u8],
    pos: usize,
    stack: Vec<Item>,
    memo: HashMap<u32, Value>,
}

fn bad(msg: impl Into<String>) -> FormatError {
    FormatError::Invalid(format!("pickle: {}", msg.into()))
}

impl<'a> Machine<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], FormatError> {
        let avail = self.b.len() - self.pos;
        if n > avail {
            return Err(FormatError::truncated("pickle stream", n, avail));
        }
        let s = &self.b[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, FormatError> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<usize, FormatError> {
        let s = self.take(2)?;
        Ok(u16::from_le_bytes([s[0], s[1]]) as usize)
    }
    fn u32(&mut self) -> Result<usize, FormatError> {
        let s = self.take(4)?;
        Ok(u32::from_le_bytes([s[0], s[1], s[2], s[3]]) as usize)
    }
    fn u64(&mut self) -> Result<usize, FormatError> {
        let s = self.take(8)?;
        let v = u64::from_le_bytes(s.try_into().unwrap());
        usize::try_from(v).map_err(|_| bad("length overflows"))
    }
    fn line(&mut self) -> Result<&'a str, FormatError> {
        let rest = &self.b[self.pos..];
        let n = rest.iter().position(|&c| c == b'\n').ok_or_else(|| bad("unterminated text argument"))?;
        self.pos += n + 1;
        let s = &rest[..n];
        let s = s.strip_suffix(b"\r").unwrap_or(s);
        std::str::from_utf8(s).map_err(|_| bad("text argument is not UTF-8"))
    }
    fn utf8(&mut self, n: usize) -> Result<String, FormatError> {
        let s = self.take(n)?;
        String::from_utf8(s.to_vec()).map_err(|_| bad("string is not UTF-8"))
    }
    fn push(&mut self, v: Value) {
        self.stack.push(Item::V(v));
    }
    fn pop(&mut self) -> Result<Value, FormatError> {
        match self.stack.pop() {
            Some(Item::V(v)) => Ok(v),
            Some(Item::Mark) => Err(bad("unexpected MARK on the stack")),
            None => Err(bad("stack underflow")),
        }
    }
    fn top_mut(&mut self) -> Result<&mut Value, FormatError> {
        match self.stack.last_mut() {
            Some(Item::V(v)) => Ok(v),
            _ => Err(bad("stack underflow")),
        }
    }
    fn pop_mark(&mut self) -> Result<Vec<Value>, FormatError> {
        let m = self.stack.iter().rposition(|i| matches!(i, Item::Mark)).ok_or_else(|| bad("MARK not found"))?;
        let items = self.stack.split_off(m + 1);
        self.stack.pop();
        Ok(items.into_iter().map(|i| if let Item::V(v) = i { v } else { Value::None }).collect())
    }
    fn memo_get(&self, k: u32) -> Result<Value, FormatError> {
        self.memo.get(&k).cloned().ok_or_else(|| bad(format!("memo key {k} missing")))
    }
    fn memo_put(&mut self, k: u32) -> Result<(), FormatError> {
        let v = match self.stack.last() {
            Some(Item::V(v)) => v.clone(),
            _ => return Err(bad("memoize of an empty stack")),
        };
        self.memo.insert(k, v);
        Ok(())
    }

    fn run(mut self) -> Result<(Value, usize), FormatError> {
        if self.b.is_empty() {
            return Err(FormatError::Empty);
        }
        loop {
            let op = self.u8()?;
            match op {
                0x80 => {
                    let proto = self.u8()?;
                    if proto > 5 {
                        return Err(FormatError::Unsupported(format!("pickle protocol {proto}")));
                    }
                }
                0x95 => {
                    self.take(8)?;
                } // FRAME: framing is transparent
                b'.' => {
                    let v = self.pop()?;
                    return Ok((v, self.pos));
                }
                b'(' => self.stack.push(Item::Mark),
                b'N' => self.push(Value::None),
                0x88 => self.push(Value::Bool(true)),
                0x89 => self.push(Value::Bool(false)),
                b'K' => {
                    let v = self.u8()? as i64;
                    self.push(Value::Int(v))
                }
                b'M' => {
                    let v = self.u16()? as i64;
                    self.push(Value::Int(v))
                }
                b'J' => {
                    let s = self.take(4)?;
                    self.push(Value::Int(i32::from_le_bytes([s[0], s[1], s[2], s[3]]) as i64))
                }
                0x8a | 0x8b => {
                    let n = if op == 0x8a { self.u8()? as usize } else { self.u32()? };
                    let s = self.take(n)?;
                    self.push(long_value(s))
                }
                b'I' => {
                    let l = self.line()?;
                    let v = match l {
                        "01" => Value::Bool(true),
                        "00" => Value::Bool(false),
                        _ => Value::Int(l.parse().map_err(|_| bad(format!("bad INT {l:?}")))?),
                    };
                    self.push(v)
                }
                b'L' => {
                    let l = self.line()?.trim_end_matches('L');
                    self.push(Value::Int(l.parse().map_err(|_| bad(format!("bad LONG {l:?}")))?))
                }
                b'F' => {
                    let l = self.line()?;
                    self.push(Value::Float(l.parse().map_err(|_| bad(format!("bad FLOAT {l:?}")))?))
                }
                b'G' => {
                    let s = self.take(8)?;
                    self.push(Value::Float(f64::from_be_bytes(s.try_into().unwrap())))
                }
                b'X' => {
                    let n = self.u32()?;
                    let s = self.utf8(n)?;
                    self.push(Value::Str(s))
                }
                0x8c => {
                    let n = self.u8()? as usize;
                    let s = self.utf8(n)?;
                    self.push(Value::Str(s))
                }
                0x8d => {
                    let n = self.u64()?;
                    let s = self.utf8(n)?;
                    self.push(Value::Str(s))
                }
                b'V' => {
                    let l = self.line()?.to_string();
                    self.push(Value::Str(l))
                }
                b'S' => {
                    let l = self.line()?;
                    let t = l.trim_matches(|c| c == '\'' || c == '"').to_string();
                    self.push(Value::Str(t))
                }
                b'T' | b'U' | b'B' | b'C' | 0x8e | 0x96 => {
                    let n = match op {
                        b'T' | b'B' => self.u32()?,
                        b'U' | b'C' => self.u8()? as usize,
                        _ => self.u64()?,
                    };
                    let s = self.take(n)?.to_vec();
                    self.push(Value::Bytes(s))
                }
                b']' => self.push(Value::List(Vec::new())),
                b')' => self.push(Value::Tuple(Vec::new())),
                b'}' => self.push(Value::Dict(Vec::new())),
                0x8f => self.push(Value::List(Vec::new())), // EMPTY_SET: kept as a list
                b'l' => {
                    let items = self.pop_mark()?;
                    self.push(Value::List(items))
                }
                b't' => {
                    let items = self.pop_mark()?;
                    self.push(Value::Tuple(items))
                }
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    let mut items = Vec::with_capacity(n);
                    for _ in 0..n {
                        items.push(self.pop()?);
                    }
                    items.reverse();
                    self.push(Value::Tuple(items))
                }
                b'd' => {
                    let items = self.pop_mark()?;
                    let d = pairs(items)?;
                    self.push(Value::Dict(d))
                }
                b'a' => {
                    let v = self.pop()?;
                    match self.top_mut()? {
                        Value::List(l) => l.push(v),
                        _ => return Err(bad("APPEND to a non-list")),
                    }
                }
                b'e' | 0x90 => {
                    let items = self.pop_mark()?;
                    match self.top_mut()? {
                        Value::List(l) => l.extend(items),
                        _ => return Err(bad("APPENDS to a non-list")),
                    }
                }
                b's' => {
                    let v = self.pop()?;
                    let k = self.pop()?;
                    match self.top_mut()? {
                        Value::Dict(d) => d.push((k, v)),
                        _ => return Err(bad("SETITEM on a non-dict")),
                    }
                }
                b'u' => {
                    let items = self.pop_mark()?;
                    let kv = pairs(items)?;
                    match self.top_mut()? {
                        Value::Dict(d) => d.extend(kv),
                        _ => return Err(bad("SETITEMS on a non-dict")),
                    }
                }
                b'p' => {
                    let k = self.line()?.parse().map_err(|_| bad("bad PUT"))?;
                    self.memo_put(k)?
                }
                b'q' => {
                    let k = self.u8()? as u32;
                    self.memo_put(k)?
                }
                b'r' => {
                    let k = self.u32()? as u32;
                    self.memo_put(k)?
                }
                0x94 => {
                    let k = self.memo.len() as u32;
                    self.memo_put(k)?
                }
                b'g' => {
                    let k = self.line()?.parse().map_err(|_| bad("bad GET"))?;
                    let v = self.memo_get(k)?;
                    self.push(v)
                }
                b'h' => {
                    let k = self.u8()? as u32;
                    let v = self.memo_get(k)?;
                    self.push(v)
                }
                b'j' => {
                    let k = self.u32()? as u32;
                    let v = self.memo_get(k)?;
                    self.push(v)
                }
                b'c' => {
                    let module = self.line()?.to_string();
                    let name = self.line()?.to_string();
                    self.push(Value::Global { module, name })
                }
                0x93 => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    match (module, name) {
                        (Value::Str(module), Value::Str(name)) => self.push(Value::Global { module, name }),
                        _ => return Err(bad("STACK_GLOBAL needs two strings")),
                    }
                }
                b'R' | 0x81 => {
                    let args = self.pop()?;
                    let callable = self.pop()?;
                    let v = reduce(callable, args)?;
                    self.push(v)
                }
                0x92 => {
                    let _kwargs = self.pop()?;
                    let args = self.pop()?;
                    let callable = self.pop()?;
                    let v = reduce(callable, args)?;
                    self.push(v)
                }
                b'b' => {
                    let state = self.pop()?;
                    match self.top_mut()? {
                        Value::Object { state: s, .. } => *s = Some(Box::new(state)),
                        Value::Dict(d) => {
                            if let Value::Dict(extra) = state {
                                d.extend(extra)
                            }
                        }
                        _ => return Err(bad("BUILD on a value that is not an object")),
                    }
                }
                b'Q' => {
                    let pid = self.pop()?;
                    self.push(Value::PersId(Box::new(pid)))
                }
                b'P' => {
                    let l = self.line()?.to_string();
                    self.push(Value::PersId(Box::new(Value::Str(l))))
                }
                b'0' => {
                    self.stack.pop().ok_or_else(|| bad("POP of an empty stack"))?;
                }
                b'1' => {
                    self.pop_mark()?;
                }
                b'2' => {
                    let v = match self.stack.last() {
                        Some(Item::V(v)) => v.clone(),
                        _ => return Err(bad("DUP of an empty stack")),
                    };
                    self.push(v)
                }
                0x97 => {} // NEXT_BUFFER/READONLY_BUFFER are out-of-band only; not supported below
                other => {
                    return Err(FormatError::Unsupported(format!(
                        "pickle opcode 0x{other:02x} at byte {}",
                        self.pos - 1
                    )))
                }
            }
        }
    }
}

fn long_value(s: &[u8]) -> Value {
    if s.is_empty() {
        return Value::Int(0);
    }
    if s.len() <= 8 {
        let neg = s[s.len() - 1] & 0x80 != 0;
        let mut buf = if neg { [0xffu8; 8] } else { [0u8; 8] };
        buf[..s.len()].copy_from_slice(s);
        Value::Int(i64::from_le_bytes(buf))
    } else {
        Value::BigInt(s.to_vec())
    }
}

fn pairs(items: Vec<Value>) -> Result<Vec<(Value, Value)>, FormatError> {
    if !items.len().is_multiple_of(2) {
        return Err(bad("odd number of dict items"));
    }
    let mut it = items.into_iter();
    let mut out = Vec::new();
    while let (Some(k), Some(v)) = (it.next(), it.next()) {
        out.push((k, v));
    }
    Ok(out)
}

/// `REDUCE`: builds an inert object; `_codecs.encode(s, 'latin1')` is evaluated to bytes.
fn reduce(callable: Value, args: Value) -> Result<Value, FormatError> {
    if let Value::Global { module, name } = &callable {
        if module == "_codecs" && name == "encode" {
            if let Value::Tuple(a) = &args {
                if let Some(Value::Str(s)) = a.first() {
                    let bytes = s
                        .chars()
                        .map(|c| u8::try_from(c as u32).map_err(|_| bad("latin1 string holds a char > 255")))
                        .collect::<Result<Vec<u8>, _>>()?;
                    return Ok(Value::Bytes(bytes));
                }
            }
        }
        if (module == "builtins" || module == "__builtin__") && (name == "bytearray" || name == "bytes") {
            if let Value::Tuple(a) = &args {
                match a.first() {
                    Some(Value::Bytes(b)) => return Ok(Value::Bytes(b.clone())),
                    None => return Ok(Value::Bytes(Vec::new())),
                    _ => {}
                }
            }
        }
    }
    Ok(Value::Object { callable: Box::new(callable), args: Box::new(args), state: None })
}

impl Value {
    /// The value under `key` of a dict with string keys.
    pub fn get(&self, key: &str) -> Option<&Value> {
        match self {
            Value::Dict(d) => d.iter().find(|(k, _)| matches!(k, Value::Str(s) if s == key)).map(|(_, v)| v),
            _ => None,
        }
    }

    /// Whether this is a call of `module.name` (numpy's `numpy.core` and `numpy._core` are equal).
    pub fn is_call_of(&self, module: &str, name: &str) -> bool {
        match self {
            Value::Object { callable, .. } => callable.is_global(module, name),
            _ => false,
        }
    }

    fn is_global(&self, module: &str, name: &str) -> bool {
        match self {
            Value::Global { module: m, name: n } => {
                n == name && (m == module || m.replace("numpy._core", "numpy.core") == module)
            }
            _ => false,
        }
    }

    /// Integer value (Python int or bool, or a numpy integer scalar).
    pub fn as_i64(&self) -> Option<i64> {
        match self {
            Value::Int(i) => Some(*i),
            Value::Bool(b) => Some(*b as i64),
            Value::Object { .. } => self.to_ndarray().ok().filter(|a| a.len() == 1).map(|a| a.to_i64_vec()[0]),
            _ => None,
        }
    }

    /// Float value (Python float or int, or a numpy scalar).
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Value::Float(f) => Some(*f),
            Value::Int(i) => Some(*i as f64),
            Value::Object { .. } => self.to_ndarray().ok().filter(|a| a.len() == 1).map(|a| a.to_f64_vec()[0]),
            _ => None,
        }
    }

    pub fn as_str(&self) -> Option<&str> {
        match self {
            Value::Str(s) => Some(s),
            _ => None,
        }
    }

    /// Interprets a pickled numpy array or scalar: `numpy.core.multiarray._reconstruct` + `BUILD`
    /// state `(version, shape, dtype, is_fortran, data)`, `numpy.core.multiarray.scalar(dtype, bytes)`,
    /// or protocol-5 `numpy.core.numeric._frombuffer(buffer, dtype, shape, order)`.
    pub fn to_ndarray(&self) -> Result<NdArray, FormatError> {
        let Value::Object { args, state, .. } = self else {
            return Err(bad("expected a numpy array object"));
        };
        let tuple = |v: &Value| -> Result<Vec<Value>, FormatError> {
            match v {
                Value::Tuple(t) | Value::List(t) => Ok(t.clone()),
                _ => Err(bad("expected a tuple")),
            }
        };
        if self.is_call_of("numpy.core.multiarray", "_reconstruct") {
            let st = tuple(state.as_deref().ok_or_else(|| bad("numpy array without state"))?)?;
            if st.len() != 5 {
                return Err(bad("numpy array state must have 5 fields"));
            }
            let shape = shape_of(&st[1])?;
            let dtype = dtype_of(&st[2])?;
            let fortran = matches!(st[3], Value::Bool(true) | Value::Int(1));
            let data = match &st[4] {
                Value::Bytes(b) => b.clone(),
                Value::Str(s) => s.as_bytes().to_vec(),
                _ => return Err(FormatError::Unsupported("numpy object arrays".into())),
            };
            return NdArray::new(dtype, shape, fortran, data);
        }
        if self.is_call_of("numpy.core.multiarray", "scalar") {
            let a = tuple(args)?;
            let dtype = dtype_of(a.first().ok_or_else(|| bad("scalar without dtype"))?)?;
            let data = match a.get(1) {
                Some(Value::Bytes(b)) => b.clone(),
                _ => return Err(bad("scalar without data bytes")),
            };
            return NdArray::new(dtype, vec![], false, data);
        }
        if self.is_call_of("numpy.core.numeric", "_frombuffer") {
            let a = tuple(args)?;
            if a.len() < 4 {
                return Err(bad("_frombuffer needs 4 arguments"));
            }
            let data = match &a[0] {
                Value::Bytes(b) => b.clone(),
                _ => return Err(FormatError::Unsupported("out-of-band pickle buffers".into())),
            };
            let dtype = dtype_of(&a[1])?;
            let shape = shape_of(&a[2])?;
            let fortran = matches!(&a[3], Value::Str(s) if s == "F");
            return NdArray::new(dtype, shape, fortran, data);
        }
        Err(bad("object is not a numpy array"))
    }
}

fn shape_of(v: &Value) -> Result<Vec<usize>, FormatError> {
    match v {
        Value::Tuple(t) | Value::List(t) => t
            .iter()
            .map(|d| d.as_i64().and_then(|d| usize::try_from(d).ok()).ok_or_else(|| bad("bad shape entry")))
            .collect(),
        _ => Err(bad("shape is not a tuple")),
    }
}

fn dtype_of(v: &Value) -> Result<DType, FormatError> {
    if !v.is_call_of("numpy", "dtype") {
        return Err(bad("expected numpy.dtype"));
    }
    let Value::Object { args, state, .. } = v else { unreachable!() };
    let descr = match args.as_ref() {
        Value::Tuple(a) => a.first().and_then(Value::as_str).ok_or_else(|| bad("dtype without a type string"))?,
        _ => return Err(bad("dtype arguments")),
    };
    let big = match state.as_deref() {
        Some(Value::Tuple(s)) => matches!(s.get(1), Some(Value::Str(o)) if o == ">"),
        _ => false,
    };
    DType::parse(descr, big)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn protocol4_list_of_dict() {
        // pickle.dumps([{'a': 1, 'b': 'x'}, 2.5], protocol=4)
        let bytes: &[u8] = b"\x80\x04\x95 \x00\x00\x00\x00\x00\x00\x00]\x94(}\x94(\x8c\x01a\x94K\x01\x8c\x01b\x94\x8c\x01x\x94uG@\x04\x00\x00\x00\x00\x00\x00e.";
        let (v, n) = parse_pickle(bytes).unwrap();
        assert_eq!(n, bytes.len());
        let Value::List(items) = v else { panic!() };
        assert_eq!(items[0].get("a").unwrap().as_i64(), Some(1));
        assert_eq!(items[0].get("b").unwrap().as_str(), Some("x"));
        assert_eq!(items[1].as_f64(), Some(2.5));
    }

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        for bytes in [&b""[..], b"\x80", b"\x80\x02K", b"t.", b"\xff", b"\x80\x02h\x05."] {
            assert!(parse_pickle(bytes).is_err());
        }
    }
}
