//! The C header of pliant's stage ABI and message catalog (`core/sdk/include/pliant.h`) and
//! the Python message catalog (`core/sdk/python/pliant/messages.py`), generated — never
//! written by hand — from the SDK itself:
//!
//! - the layouts (field names, types, order, docs) from the SDK's source (`abi.rs`, `msg.rs`,
//!   `limits.rs`, compiled into this crate with `include_str!`), parsed with `syn`;
//! - every number (ABI version, magic, limits, type ids, sizes, codes) from the compiled SDK,
//!   so no value is copied by hand;
//! - each struct's C layout computed by C's rules, checked here against Rust's `size_of` (the
//!   generator refuses to write a header that disagrees) and in the header by `static_assert`s
//!   of every size and field offset, so a C or C++ compiler refuses a header that is not the
//!   SDK's.
//!
//! `cargo run -p pliant-bindgen` rewrites both files; its tests (and so CI) fail when a file
//! in the repository is not what the SDK generates.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use pliant_sdk::abi;
use syn::{Attribute, Expr, Fields, Item, Lit, Type};

const ABI_RS: &str = include_str!("../../sdk/src/abi.rs");
const MSG_RS: &str = include_str!("../../sdk/src/msg.rs");
const LIMITS_RS: &str = include_str!("../../sdk/src/limits.rs");

/// Where the header lives, from the workspace root.
pub const HEADER_PATH: &str = "core/sdk/include/pliant.h";
/// Where the Python catalog lives, from the workspace root.
pub const PYTHON_PATH: &str = "core/sdk/python/pliant/messages.py";

/// The ABI's structs in the order C needs them (each after what it contains).
const ABI_STRUCTS: &[&str] = &[
    "StrRef",
    "PortDesc",
    "PortTable",
    "StageDesc",
    "MotionLimits",
    "CreateContext",
    "ErrorBuf",
    "EventSlot",
    "TickInfo",
    "InputSlot",
    "OutputSlot",
];
/// The ABI's function types, then the header that holds them.
const ABI_FUNCTIONS: &[&str] = &[
    "CreateFn",
    "StepFn",
    "DestroyFn",
    "StartFn",
    "StopFn",
    "EntryFn",
    "PortsFn",
];

/// Rust's size of every struct the header declares: what the computed C layout must equal.
fn rust_sizes() -> BTreeMap<&'static str, usize> {
    use core::mem::size_of;
    let mut m: BTreeMap<&'static str, usize> = [
        ("StrRef", size_of::<abi::StrRef>()),
        ("PortDesc", size_of::<abi::PortDesc>()),
        ("PortTable", size_of::<abi::PortTable>()),
        ("StageDesc", size_of::<abi::StageDesc>()),
        ("MotionLimits", size_of::<pliant_sdk::MotionLimits>()),
        ("CreateContext", size_of::<abi::CreateContext>()),
        ("ErrorBuf", size_of::<abi::ErrorBuf>()),
        ("EventSlot", size_of::<abi::EventSlot>()),
        ("TickInfo", size_of::<abi::TickInfo>()),
        ("InputSlot", size_of::<abi::InputSlot>()),
        ("OutputSlot", size_of::<abi::OutputSlot>()),
        ("PluginHeader", size_of::<abi::PluginHeader>()),
        ("Header", size_of::<pliant_sdk::Header>()),
    ]
    .into_iter()
    .collect();
    for m_info in pliant_sdk::CATALOG {
        m.insert(m_info.short_name, m_info.size);
    }
    m
}

/// Rust's alignment of every struct the header declares.
fn rust_aligns() -> BTreeMap<&'static str, usize> {
    use core::mem::align_of;
    let mut m: BTreeMap<&'static str, usize> = [
        ("StrRef", align_of::<abi::StrRef>()),
        ("PortDesc", align_of::<abi::PortDesc>()),
        ("PortTable", align_of::<abi::PortTable>()),
        ("StageDesc", align_of::<abi::StageDesc>()),
        ("MotionLimits", align_of::<pliant_sdk::MotionLimits>()),
        ("CreateContext", align_of::<abi::CreateContext>()),
        ("ErrorBuf", align_of::<abi::ErrorBuf>()),
        ("EventSlot", align_of::<abi::EventSlot>()),
        ("TickInfo", align_of::<abi::TickInfo>()),
        ("InputSlot", align_of::<abi::InputSlot>()),
        ("OutputSlot", align_of::<abi::OutputSlot>()),
        ("PluginHeader", align_of::<abi::PluginHeader>()),
        ("Header", align_of::<pliant_sdk::Header>()),
    ]
    .into_iter()
    .collect();
    for m_info in pliant_sdk::CATALOG {
        m.insert(m_info.short_name, m_info.align);
    }
    m
}

/// The ceilings of a pipeline without a `limits:` block ([`pliant_sdk::MotionLimits::DEFAULT`]),
/// by field, in the struct's order (checked against the source's fields where used).
fn default_limits() -> [(&'static str, f64); 4] {
    let d = pliant_sdk::MotionLimits::DEFAULT;
    [
        ("cartesian_speed_m_s", d.cartesian_speed_m_s),
        ("cartesian_accel_m_s2", d.cartesian_accel_m_s2),
        ("contact_threshold_n", d.contact_threshold_n),
        ("joint_speed_rad_s", d.joint_speed_rad_s),
    ]
}

/// The constants array lengths are written with.
fn array_len(name: &str) -> usize {
    match name {
        "JOINTS" => pliant_sdk::JOINTS,
        "MAX_ARM_JOINTS" => pliant_sdk::MAX_ARM_JOINTS,
        "EVENT_VALUES" => abi::EVENT_VALUES,
        other => panic!("an array length `{other}` the generator does not know: add it"),
    }
}

struct Field {
    name: String,
    ty: Type,
    doc: String,
}

struct Struct {
    name: String,
    doc: String,
    fields: Vec<Field>,
}

/// A named code type (`named_codes!`): its name, doc and codes.
struct Codes {
    name: String,
    doc: String,
    codes: Vec<(String, u32, String)>,
}

/// What the SDK's source declares.
#[derive(Default)]
struct Source {
    structs: BTreeMap<String, Struct>,
    aliases: BTreeMap<String, (Type, String)>,
    codes: Vec<Codes>,
    /// `impl T { pub const NAME: u32 = 1; }`: (type, name, value, doc).
    consts: Vec<(String, String, u64, String)>,
}

fn doc_of(attrs: &[Attribute]) -> String {
    let lines: Vec<String> = attrs
        .iter()
        .filter(|a| a.path().is_ident("doc"))
        .filter_map(|a| match &a.meta {
            syn::Meta::NameValue(nv) => match &nv.value {
                Expr::Lit(l) => match &l.lit {
                    Lit::Str(s) => Some(s.value().trim().to_string()),
                    _ => None,
                },
                _ => None,
            },
            _ => None,
        })
        .collect();
    // The first paragraph, one line: enough for a C reader; the Rust docs have the rest.
    let mut out = String::new();
    for l in lines {
        if l.is_empty() {
            break;
        }
        if !out.is_empty() {
            out.push(' ');
        }
        out.push_str(&l);
    }
    // Rustdoc links `[`x`]` read as x; units in brackets (`[ns]`) stay.
    out.replace("*/", "* /")
        .replace("[`", "")
        .replace("`]", "")
        .replace('`', "")
        .replace("crate::", "")
}

fn is_repr_c(attrs: &[Attribute]) -> bool {
    attrs
        .iter()
        .any(|a| a.path().is_ident("repr") && a.meta.to_token_stream_string().contains("C"))
}

trait TokensText {
    fn to_token_stream_string(&self) -> String;
}
impl<T: quote::ToTokens> TokensText for T {
    fn to_token_stream_string(&self) -> String {
        self.to_token_stream().to_string()
    }
}

/// `named_codes! { #[doc] Name { #[doc] CODE = 1, … } }`.
struct CodesMacro(Codes);

impl syn::parse::Parse for CodesMacro {
    fn parse(input: syn::parse::ParseStream) -> syn::Result<Self> {
        let attrs = input.call(Attribute::parse_outer)?;
        let name: syn::Ident = input.parse()?;
        let body;
        syn::braced!(body in input);
        let mut codes = Vec::new();
        while !body.is_empty() {
            let cattrs = body.call(Attribute::parse_outer)?;
            let code: syn::Ident = body.parse()?;
            body.parse::<syn::Token![=]>()?;
            let value: syn::LitInt = body.parse()?;
            codes.push((code.to_string(), value.base10_parse()?, doc_of(&cattrs)));
            if body.peek(syn::Token![,]) {
                body.parse::<syn::Token![,]>()?;
            }
        }
        Ok(CodesMacro(Codes {
            name: name.to_string(),
            doc: doc_of(&attrs),
            codes,
        }))
    }
}

fn read_source() -> Source {
    let mut src = Source::default();
    for text in [ABI_RS, MSG_RS, LIMITS_RS] {
        let file = syn::parse_file(text).expect("the SDK's source parses");
        for item in file.items {
            match item {
                Item::Struct(s) if is_repr_c(&s.attrs) => {
                    let Fields::Named(named) = &s.fields else {
                        continue;
                    };
                    let fields = named
                        .named
                        .iter()
                        .map(|f| Field {
                            name: f.ident.as_ref().expect("named").to_string(),
                            ty: f.ty.clone(),
                            doc: doc_of(&f.attrs),
                        })
                        .collect();
                    src.structs.insert(
                        s.ident.to_string(),
                        Struct {
                            name: s.ident.to_string(),
                            doc: doc_of(&s.attrs),
                            fields,
                        },
                    );
                }
                Item::Type(t) => {
                    src.aliases
                        .insert(t.ident.to_string(), ((*t.ty).clone(), doc_of(&t.attrs)));
                }
                Item::Macro(m) if m.mac.path.is_ident("named_codes") => {
                    let CodesMacro(c) = m.mac.parse_body().expect("named_codes! parses");
                    src.codes.push(c);
                }
                Item::Impl(i) if i.trait_.is_none() => {
                    let Type::Path(p) = &*i.self_ty else {
                        continue;
                    };
                    let ty = p.path.segments.last().expect("a type").ident.to_string();
                    for it in &i.items {
                        if let syn::ImplItem::Const(c) = it
                            && matches!(c.vis, syn::Visibility::Public(_))
                            && let Expr::Lit(l) = &c.expr
                            && let Lit::Int(v) = &l.lit
                        {
                            src.consts.push((
                                ty.clone(),
                                c.ident.to_string(),
                                v.base10_parse().expect("an integer"),
                                doc_of(&c.attrs),
                            ));
                        }
                    }
                }
                _ => {}
            }
        }
    }
    src
}

/// `SafetyMode` → `SAFETY_MODE`.
fn screaming(name: &str) -> String {
    let mut out = String::new();
    for (k, c) in name.chars().enumerate() {
        if c.is_ascii_uppercase() && k > 0 {
            out.push('_');
        }
        out.push(c.to_ascii_uppercase());
    }
    out
}

/// A C type: its text before the name, after the name (an array's `[N]`), size and alignment.
struct CType {
    before: String,
    after: String,
    size: usize,
    align: usize,
}

struct Generator {
    src: Source,
    /// Size and alignment of each struct declared so far.
    layouts: BTreeMap<String, (usize, usize)>,
    out: String,
    asserts: String,
}

impl Generator {
    fn is_code(&self, name: &str) -> bool {
        self.src.codes.iter().any(|c| c.name == name)
    }

    fn c_type(&self, ty: &Type) -> CType {
        let prim = |c: &str, n: usize| CType {
            before: c.to_string(),
            after: String::new(),
            size: n,
            align: n,
        };
        match ty {
            Type::Path(p) => {
                let name = p.path.segments.last().expect("a type").ident.to_string();
                match name.as_str() {
                    "u8" => prim("uint8_t", 1),
                    "u16" => prim("uint16_t", 2),
                    "u32" => prim("uint32_t", 4),
                    "u64" => prim("uint64_t", 8),
                    "i8" => prim("int8_t", 1),
                    "i16" => prim("int16_t", 2),
                    "i32" => prim("int32_t", 4),
                    "i64" => prim("int64_t", 8),
                    "f32" => prim("float", 4),
                    "f64" => prim("double", 8),
                    "usize" => prim("size_t", core::mem::size_of::<usize>()),
                    "c_void" => prim("void", 0),
                    n if self.is_code(n) => prim(&format!("pliant_{n}"), 4),
                    n if self.src.aliases.contains_key(n) => {
                        let mut t = self.c_type(&self.src.aliases[n].0);
                        t.before = format!("pliant_{n}");
                        t
                    }
                    n => {
                        let (size, align) = *self
                            .layouts
                            .get(n)
                            .unwrap_or_else(|| panic!("`{n}` is used before it is declared"));
                        CType {
                            before: format!("pliant_{n}"),
                            after: String::new(),
                            size,
                            align,
                        }
                    }
                }
            }
            Type::Ptr(p) => {
                let inner = match &*p.elem {
                    Type::Ptr(_) => self.c_type(&p.elem).before,
                    Type::Path(_) => self.c_type_name_only(&p.elem),
                    other => panic!(
                        "a pointer to {} is not supported",
                        other.to_token_stream_string()
                    ),
                };
                let konst = if p.const_token.is_some() {
                    "const "
                } else {
                    ""
                };
                CType {
                    before: format!("{konst}{inner}*"),
                    after: String::new(),
                    size: core::mem::size_of::<usize>(),
                    align: core::mem::size_of::<usize>(),
                }
            }
            Type::Array(a) => {
                let inner = self.c_type(&a.elem);
                let n = match &a.len {
                    Expr::Lit(l) => match &l.lit {
                        Lit::Int(i) => i.base10_parse().expect("a length"),
                        _ => panic!("an array length that is not an integer"),
                    },
                    Expr::Path(p) => {
                        array_len(&p.path.segments.last().expect("a name").ident.to_string())
                    }
                    other => panic!("array length {}", other.to_token_stream_string()),
                };
                CType {
                    before: inner.before,
                    after: format!("[{n}]{}", inner.after),
                    size: inner.size * n,
                    align: inner.align,
                }
            }
            Type::BareFn(_) => CType {
                before: "void*".into(),
                after: String::new(),
                size: core::mem::size_of::<usize>(),
                align: core::mem::size_of::<usize>(),
            },
            other => panic!("type {} is not supported", other.to_token_stream_string()),
        }
    }

    /// A type's C name for use behind a pointer (a struct need not be complete there).
    fn c_type_name_only(&self, ty: &Type) -> String {
        if let Type::Path(p) = ty {
            let name = p.path.segments.last().expect("a type").ident.to_string();
            if self.src.structs.contains_key(&name) && !self.layouts.contains_key(&name) {
                return format!("pliant_{name}");
            }
        }
        self.c_type(ty).before
    }

    fn function_typedef(&mut self, name: &str) {
        let (ty, doc) = &self.src.aliases[name];
        let Type::BareFn(f) = ty else {
            panic!("`{name}` is not a function type");
        };
        let ret = match &f.output {
            syn::ReturnType::Default => "void".to_string(),
            syn::ReturnType::Type(_, t) => self.c_type_name_only(t),
        };
        let args: Vec<String> = f
            .inputs
            .iter()
            .map(|a| {
                let n = a
                    .name
                    .as_ref()
                    .map(|(i, _)| format!(" {i}"))
                    .unwrap_or_default();
                format!("{}{n}", self.c_type_name_only(&a.ty))
            })
            .collect();
        let args = if args.is_empty() {
            "void".to_string()
        } else {
            args.join(", ")
        };
        let _ = writeln!(self.out, "/** {doc} */");
        let _ = writeln!(self.out, "typedef {ret} (*pliant_{name})({args});\n");
    }

    fn declare(&mut self, name: &str) {
        let s = self
            .src
            .structs
            .get(name)
            .unwrap_or_else(|| panic!("no #[repr(C)] struct `{name}` in the SDK"));
        let mut text = format!("/** {} */\nstruct pliant_{} {{\n", s.doc, s.name);
        let (mut offset, mut align) = (0usize, 1usize);
        let mut asserts = String::new();
        for f in &s.fields {
            let t = self.c_type(&f.ty);
            offset = offset.div_ceil(t.align.max(1)) * t.align.max(1);
            align = align.max(t.align);
            let doc = if f.doc.is_empty() {
                "Padding: write 0."
            } else {
                &f.doc
            };
            let _ = writeln!(
                text,
                "    /** {doc} */\n    {} {}{};",
                t.before, f.name, t.after
            );
            let _ = writeln!(
                asserts,
                "PLIANT_STATIC_ASSERT(offsetof(pliant_{}, {}) == {offset}, \"pliant_{}.{} is at byte {offset} in Rust\");",
                s.name, f.name, s.name, f.name
            );
            offset += t.size;
        }
        let size = offset.div_ceil(align) * align;
        let rust = rust_sizes()[s.name.as_str()];
        assert_eq!(
            size, rust,
            "the C layout of {} ({size} bytes) differs from Rust's ({rust}): the generator's type rules need a look",
            s.name
        );
        assert_eq!(
            align,
            rust_aligns()[s.name.as_str()],
            "the C alignment of {}",
            s.name
        );
        text.push_str("};\n\n");
        let _ = writeln!(
            self.asserts,
            "PLIANT_STATIC_ASSERT(sizeof(pliant_{0}) == {size}, \"pliant_{0} is {size} bytes in Rust\");\nPLIANT_STATIC_ASSERT(PLIANT_ALIGNOF(pliant_{0}) == {align}, \"pliant_{0} is aligned to {align} bytes in Rust\");",
            s.name
        );
        self.asserts.push_str(&asserts);
        self.out.push_str(&text);
        self.layouts.insert(s.name.clone(), (size, align));
    }
}

/// The whole header, in the order C needs it.
pub fn generate() -> String {
    let mut g = Generator {
        src: read_source(),
        layouts: BTreeMap::new(),
        out: String::new(),
        asserts: String::new(),
    };
    let messages: Vec<&pliant_sdk::MessageInfo> = pliant_sdk::CATALOG.iter().collect();
    g.constants();
    g.default_limits();
    g.forward_declarations(&messages);
    g.named_codes();
    g.abi_structs();
    g.messages(&messages);
    g.layout_asserts();
    g.cpp_traits(&messages);
    g.out
}

impl Generator {
    /// The header's opening, includes and the ABI's constants (from the compiled SDK).
    fn constants(&mut self) {
        let _ = write!(
            self.out,
            r#"/* pliant.h — the C ABI of a pliant stage plugin and the message catalog.
 *
 * GENERATED by `cargo run -p pliant-bindgen` from the SDK (core/sdk/src/abi.rs, msg.rs,
 * limits.rs and its compiled values). Do not edit: CI fails when this file is not what the
 * SDK generates. C11 or C++17. Units are SI (m, s, N, N·m, rad).
 *
 * A plugin is a shared library exporting PLIANT_ENTRY_SYMBOL, a function returning a pointer
 * to a static pliant_PluginHeader. C++ stages: include pliant.hpp (the Stage base class and
 * PLIANT_EXPORT_STAGE), which fills the header for you.
 */
#ifndef PLIANT_H
#define PLIANT_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
#define PLIANT_STATIC_ASSERT(c, m) static_assert(c, m)
#define PLIANT_ALIGNOF(t) alignof(t)
extern "C" {{
#else
#define PLIANT_STATIC_ASSERT(c, m) _Static_assert(c, m)
#define PLIANT_ALIGNOF(t) _Alignof(t)
#endif

/* The ABI. */
#define PLIANT_ABI_VERSION {abi}u
#define PLIANT_MAGIC 0x{magic:016x}ull
#define PLIANT_ENTRY_SYMBOL "{entry}"
#define PLIANT_SDK_VERSION "{sdk}"
#define PLIANT_TARGET "{target}"
#define PLIANT_MAX_VALUES {max_values}
#define PLIANT_MAX_EVENTS {max_events}
#define PLIANT_EVENTS_PER_STEP {per_step}
#define PLIANT_EVENT_VALUES {event_values}
#define PLIANT_USES_ROBOT {uses_robot}u
#define PLIANT_USES_FLAT_SETTINGS {uses_flat}u
#define PLIANT_USES_CONFIG_PORTS {uses_ports}u
#define PLIANT_PORTS_SYMBOL "{ports_symbol}"
#define PLIANT_MAX_PORTS {max_ports}
#define PLIANT_STATUS_OK {ok}u
#define PLIANT_STATUS_ERROR {error}u
#define PLIANT_STATUS_PANIC {panic}u
#define PLIANT_ORIGIN_CONFIG {oc}u
#define PLIANT_ORIGIN_ROBOT {or}u
#define PLIANT_NEVER_WRITTEN {never}u
#define PLIANT_JOINTS {joints}
#define PLIANT_MAX_ARM_JOINTS {arm_joints}

"#,
            abi = abi::ABI_VERSION,
            magic = abi::MAGIC,
            entry = abi::ENTRY_SYMBOL,
            sdk = abi::SDK_VERSION,
            target = abi::TARGET,
            max_values = abi::MAX_VALUES,
            max_events = abi::MAX_EVENTS,
            per_step = abi::EVENTS_PER_STEP,
            event_values = abi::EVENT_VALUES,
            uses_robot = abi::USES_ROBOT,
            uses_flat = abi::USES_FLAT_SETTINGS,
            uses_ports = abi::USES_CONFIG_PORTS,
            ports_symbol = abi::PORTS_SYMBOL,
            max_ports = abi::MAX_PORTS,
            ok = abi::STATUS_OK,
            error = abi::STATUS_ERROR,
            panic = abi::STATUS_PANIC,
            oc = abi::ORIGIN_CONFIG,
            or = abi::ORIGIN_ROBOT,
            never = abi::NEVER_WRITTEN,
            joints = pliant_sdk::JOINTS,
            arm_joints = pliant_sdk::MAX_ARM_JOINTS,
        );
    }

    /// `PLIANT_DEFAULT_LIMITS`, the ceilings of a pipeline without `limits:` (as an initialiser
    /// of `pliant_MotionLimits`), for tests of stages outside the runtime.
    fn default_limits(&mut self) {
        let names: Vec<&str> = self.src.structs["MotionLimits"]
            .fields
            .iter()
            .map(|f| f.name.as_str())
            .collect();
        let limits = default_limits();
        assert_eq!(
            names,
            limits.iter().map(|(n, _)| *n).collect::<Vec<_>>(),
            "MotionLimits' fields"
        );
        let values: Vec<String> = limits.iter().map(|(_, v)| format!("{v:?}")).collect();
        let _ = writeln!(
            self.out,
            "/* The ceilings of a pipeline without a `limits:` block ({}). */\n#define PLIANT_DEFAULT_LIMITS {{{}}}\n",
            names.join(", "),
            values.join(", ")
        );
    }

    /// Every struct by name, so pointers and function types may name any of them.
    fn forward_declarations(&mut self, messages: &[&pliant_sdk::MessageInfo]) {
        let mut all: Vec<String> = ABI_STRUCTS.iter().map(|s| s.to_string()).collect();
        all.push("PluginHeader".into());
        all.push("Header".into());
        all.extend(messages.iter().map(|m| m.short_name.to_string()));
        for s in &all {
            let _ = writeln!(self.out, "typedef struct pliant_{s} pliant_{s};");
        }
        self.out.push('\n');
    }

    /// The status types and the named codes (`PLIANT_SAFETY_MODE_STANDBY`).
    fn named_codes(&mut self) {
        for (name, (ty, doc)) in self.src.aliases.clone() {
            if matches!(ty, Type::Path(_)) && (name == "Status" || name == "Staleness") {
                let t = self.c_type(&ty);
                let _ = writeln!(
                    self.out,
                    "/** {doc} */\ntypedef {} pliant_{name};",
                    t.before
                );
            }
        }
        self.out
            .push_str("\n/* Named codes: numbers with a meaning (ModeReport::mode, …). */\n");
        for c in &self.src.codes {
            let _ = writeln!(
                self.out,
                "/** {} */\ntypedef uint32_t pliant_{};",
                c.doc, c.name
            );
            for (code, value, doc) in &c.codes {
                let _ = writeln!(
                    self.out,
                    "#define PLIANT_{}_{code} {value}u /**< {doc} */",
                    screaming(&c.name)
                );
            }
        }
    }

    /// The ABI's structs, function types and the plugin header.
    fn abi_structs(&mut self) {
        self.out.push_str("\n/* The ABI's structs. */\n\n");
        for s in ABI_STRUCTS {
            self.declare(s);
        }
        for f in ABI_FUNCTIONS {
            self.function_typedef(f);
        }
        self.declare_plugin_header();
    }

    /// The messages with their type names, ids and flags.
    fn messages(&mut self, messages: &[&pliant_sdk::MessageInfo]) {
        self.out
            .push_str("/* The messages. Each starts with a pliant_Header. */\n\n");
        self.declare("Header");
        for m in messages {
            self.declare(m.short_name);
            let upper = screaming(m.short_name);
            let _ = writeln!(
                self.out,
                "#define PLIANT_{upper}_TYPE_NAME \"{}\"\n#define PLIANT_{upper}_TYPE_ID 0x{:016x}ull\n",
                m.type_name, m.type_id
            );
        }
        let consts: Vec<_> = self
            .src
            .consts
            .iter()
            .filter(|(ty, ..)| messages.iter().any(|m| m.short_name == ty))
            .map(|(ty, name, value, doc)| {
                format!(
                    "#define PLIANT_{}_{name} {value}u /**< {doc} */\n",
                    screaming(ty)
                )
            })
            .collect();
        self.out.push_str("/* Flags and statuses of messages. */\n");
        self.out.push_str(&consts.concat());
    }

    /// The static asserts collected while declaring.
    fn layout_asserts(&mut self) {
        let _ = write!(
            self.out,
            "\n/* Every size and offset is Rust's: a compiler refuses a header that is not the SDK's. */\n{}",
            self.asserts
        );
    }

    /// `pliant::message<T>` for C++, and the end of the header.
    fn cpp_traits(&mut self, messages: &[&pliant_sdk::MessageInfo]) {
        self.out.push_str("\n#ifdef __cplusplus\n} /* extern \"C\" */\n\nnamespace pliant {\n/** What a message type is: its catalog id and names (used by pliant.hpp's ports). */\ntemplate <class T> struct message;\n");
        for m in messages {
            let _ = writeln!(
                self.out,
                "template <> struct message<pliant_{0}> {{\n    static constexpr uint64_t type_id = 0x{1:016x}ull;\n    static constexpr const char* type_name = \"{2}\";\n    static constexpr const char* short_name = \"{0}\";\n}};",
                m.short_name, m.type_id, m.type_name
            );
        }
        self.out
            .push_str("} /* namespace pliant */\n#endif\n\n#endif /* PLIANT_H */\n");
    }
}

impl Generator {
    /// The plugin header: its function pointers have the function types above.
    fn declare_plugin_header(&mut self) {
        let s = &self.src.structs["PluginHeader"];
        let mut text = format!("/** {} */\nstruct pliant_PluginHeader {{\n", s.doc);
        let (mut offset, mut asserts) = (0usize, String::new());
        for f in &s.fields {
            let (before, size) = match &f.ty {
                Type::Path(p) => {
                    let n = p.path.segments.last().expect("a type").ident.to_string();
                    if ABI_FUNCTIONS.contains(&n.as_str()) {
                        (format!("pliant_{n}"), core::mem::size_of::<usize>())
                    } else {
                        let t = self.c_type(&f.ty);
                        (t.before, t.size)
                    }
                }
                _ => {
                    let t = self.c_type(&f.ty);
                    (t.before, t.size)
                }
            };
            offset = offset.div_ceil(size.min(8)) * size.min(8);
            let _ = writeln!(text, "    /** {} */\n    {before} {};", f.doc, f.name);
            let _ = writeln!(
                asserts,
                "PLIANT_STATIC_ASSERT(offsetof(pliant_PluginHeader, {0}) == {offset}, \"pliant_PluginHeader.{0} is at byte {offset} in Rust\");",
                f.name
            );
            offset += size;
        }
        let size = offset.div_ceil(8) * 8;
        assert_eq!(
            size,
            rust_sizes()["PluginHeader"],
            "PluginHeader's C layout"
        );
        assert_eq!(rust_aligns()["PluginHeader"], 8, "PluginHeader's alignment");
        text.push_str("};\n\n");
        let _ = writeln!(
            self.asserts,
            "PLIANT_STATIC_ASSERT(sizeof(pliant_PluginHeader) == {size}, \"pliant_PluginHeader is {size} bytes in Rust\");\nPLIANT_STATIC_ASSERT(PLIANT_ALIGNOF(pliant_PluginHeader) == 8, \"pliant_PluginHeader is aligned to 8 bytes in Rust\");"
        );
        self.asserts.push_str(&asserts);
        self.out.push_str(&text);
        self.layouts.insert("PluginHeader".into(), (size, 8));
    }
}

/// The ctypes spelling of a C type of the header.
fn ctypes_of(c: &CType) -> String {
    let base = match c.before.as_str() {
        "uint8_t" => "ctypes.c_uint8".to_string(),
        "uint16_t" => "ctypes.c_uint16".into(),
        "uint32_t" => "ctypes.c_uint32".into(),
        "uint64_t" => "ctypes.c_uint64".into(),
        "int8_t" => "ctypes.c_int8".into(),
        "int16_t" => "ctypes.c_int16".into(),
        "int32_t" => "ctypes.c_int32".into(),
        "int64_t" => "ctypes.c_int64".into(),
        "float" => "ctypes.c_float".into(),
        "double" => "ctypes.c_double".into(),
        other => match other.strip_prefix("pliant_") {
            // A named code is a u32 on the wire.
            Some(n) if c.size == 4 && c.after.is_empty() && !n.is_empty() && c.align == 4 => {
                "ctypes.c_uint32".into()
            }
            Some(n) => n.to_string(),
            None => panic!("no ctypes type for `{other}`"),
        },
    };
    let dims: Vec<&str> = c
        .after
        .split(['[', ']'])
        .filter(|d| !d.is_empty())
        .collect();
    dims.iter().rev().fold(base, |t, d| format!("({t} * {d})"))
}

/// A Python string literal.
fn py_str(s: &str) -> String {
    format!("{:?}", s)
}

/// The Python catalog: each message as a `ctypes.Structure` with the catalog's field names
/// (SI units), its type name and id, its flags; the named codes as `enum.IntEnum`s; and, at
/// import, a check of every size and offset against Rust's.
pub fn generate_python() -> String {
    let mut g = Generator {
        src: read_source(),
        layouts: BTreeMap::new(),
        out: String::new(),
        asserts: String::new(),
    };
    // Lay every struct out as the header does (the C text is not used here).
    for s in ABI_STRUCTS {
        g.declare(s);
    }
    g.declare("Header");
    let messages: Vec<&pliant_sdk::MessageInfo> = pliant_sdk::CATALOG.iter().collect();
    for m in &messages {
        g.declare(m.short_name);
    }
    let mut out = format!(
        r#""""The message catalog of pliant, as ctypes structures.

GENERATED by `cargo run -p pliant-bindgen` from the SDK (core/sdk/src/msg.rs and its compiled
values). Do not edit: CI fails when this file is not what the SDK generates. Field names are
the catalog's, in SI units (m, s, N, N·m, rad); every message starts with a `Header`. The
layouts equal the Rust structs byte for byte: this module checks every size and offset when it
is imported.
"""

import ctypes
import enum

ABI_VERSION = {abi}
SDK_VERSION = {sdk}
JOINTS = {joints}
MAX_ARM_JOINTS = {arm_joints}
#: The ceilings of a pipeline without a `limits:` block.
DEFAULT_LIMITS = {{{limits}}}

"#,
        abi = abi::ABI_VERSION,
        sdk = py_str(abi::SDK_VERSION),
        joints = pliant_sdk::JOINTS,
        arm_joints = pliant_sdk::MAX_ARM_JOINTS,
        limits = default_limits()
            .iter()
            .map(|(n, v)| format!("{n:?}: {v:?}"))
            .collect::<Vec<_>>()
            .join(", "),
    );
    for c in &g.src.codes {
        let _ = writeln!(
            out,
            "\nclass {}(enum.IntEnum):\n    {}\n",
            c.name,
            py_str(&c.doc)
        );
        for (code, value, _) in &c.codes {
            let _ = writeln!(out, "    {code} = {value}");
        }
        out.push('\n');
    }
    let mut checks = String::new();
    let structs: Vec<&str> = std::iter::once("Header")
        .chain(messages.iter().map(|m| m.short_name))
        .collect();
    for name in &structs {
        let s = &g.src.structs[*name];
        let info = messages.iter().find(|m| m.short_name == *name);
        let _ = writeln!(
            out,
            "\n\nclass {name}(ctypes.Structure):\n    {}\n",
            py_str(&s.doc)
        );
        if let Some(m) = info {
            let _ = writeln!(
                out,
                "    TYPE_NAME = {}\n    TYPE_ID = 0x{:016x}",
                py_str(m.type_name),
                m.type_id
            );
        }
        for (ty, cname, value, _) in &g.src.consts {
            if ty == name {
                let _ = writeln!(out, "    {cname} = {value}");
            }
        }
        out.push_str("    _fields_ = [\n");
        let mut offset = 0usize;
        for f in &s.fields {
            let t = g.c_type(&f.ty);
            offset = offset.div_ceil(t.align.max(1)) * t.align.max(1);
            let _ = writeln!(out, "        ({}, {}),", py_str(&f.name), ctypes_of(&t));
            let _ = writeln!(checks, "    ({name}, {}, {offset}),", py_str(&f.name));
            offset += t.size;
        }
        out.push_str("    ]\n");
    }
    let _ = writeln!(
        out,
        "\n\n#: Every message type, in the catalog's order.\nCATALOG = [{}]\n\n#: Each type by its catalog type id.\nBY_TYPE_ID = {{m.TYPE_ID: m for m in CATALOG}}\n",
        messages
            .iter()
            .map(|m| m.short_name)
            .collect::<Vec<_>>()
            .join(", ")
    );
    let sizes: Vec<String> = structs
        .iter()
        .map(|n| format!("    ({n}, {}),", g.layouts[*n].0))
        .collect();
    let _ = write!(
        out,
        "_SIZES = [\n{}\n]\n_OFFSETS = [\n{checks}]\n\n\ndef _check_layouts():\n    for cls, size in _SIZES:\n        if ctypes.sizeof(cls) != size:\n            raise ImportError(f\"pliant.messages: {{cls.__name__}} is {{ctypes.sizeof(cls)}} bytes here, {{size}} in Rust: regenerate with `cargo run -p pliant-bindgen`\")\n    for cls, field, offset in _OFFSETS:\n        if getattr(cls, field).offset != offset:\n            raise ImportError(f\"pliant.messages: {{cls.__name__}}.{{field}} is at byte {{getattr(cls, field).offset}} here, {{offset}} in Rust\")\n\n\n_check_layouts()\n",
        sizes.join("\n")
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn workspace_file(path: &str) -> std::path::PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../..")
            .join(path)
    }

    #[test]
    fn the_checked_in_header_is_what_the_sdk_generates() {
        let path = workspace_file(HEADER_PATH);
        let now = generate();
        if std::env::var_os("PLIANT_BLESS").is_some() {
            std::fs::write(&path, &now).unwrap();
        }
        let checked_in = std::fs::read_to_string(&path).unwrap_or_default();
        assert!(
            checked_in == now,
            "{HEADER_PATH} is not what the SDK generates: run `cargo run -p pliant-bindgen` and commit it"
        );
    }

    #[test]
    fn the_checked_in_python_catalog_is_what_the_sdk_generates() {
        let path = workspace_file(PYTHON_PATH);
        let now = generate_python();
        if std::env::var_os("PLIANT_BLESS").is_some() {
            std::fs::write(&path, &now).unwrap();
        }
        let checked_in = std::fs::read_to_string(&path).unwrap_or_default();
        assert!(
            checked_in == now,
            "{PYTHON_PATH} is not what the SDK generates: run `cargo run -p pliant-bindgen` and commit it"
        );
    }

    #[test]
    fn python_imports_the_catalog_and_its_layouts_are_rusts() {
        // Python's own ctypes lays the structures out; the module checks them on import, and
        // this reads a Wrench written by Rust back through it.
        let w = pliant_sdk::Wrench {
            force: [1.5, -2.0, 3.25],
            frame: 1,
            flags: pliant_sdk::Wrench::UNTARED,
            ..Default::default()
        };
        let bytes: Vec<String> = pliant_sdk::as_bytes(&w)
            .iter()
            .map(|b| b.to_string())
            .collect();
        let script = format!(
            "import sys; sys.path.insert(0, {dir:?})\nfrom pliant import messages as m\n\
             w = m.Wrench.from_buffer_copy(bytes([{b}]))\n\
             assert list(w.force) == [1.5, -2.0, 3.25], list(w.force)\n\
             assert w.frame == 1 and w.flags == m.Wrench.UNTARED\n\
             assert m.BY_TYPE_ID[{id}] is m.Wrench\n\
             assert m.SafetyMode.STANDBY == 1\n\
             print(len(m.CATALOG))",
            dir = workspace_file("core/sdk/python").display().to_string(),
            b = bytes.join(","),
            id = <pliant_sdk::Wrench as pliant_sdk::Message>::TYPE_ID,
        );
        let Ok(out) = std::process::Command::new("python3")
            .args(["-c", &script])
            .output()
        else {
            eprintln!("skipped: no python3 on this machine");
            return;
        };
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert_eq!(
            String::from_utf8_lossy(&out.stdout).trim(),
            pliant_sdk::CATALOG.len().to_string()
        );
    }

    #[test]
    fn the_header_compiles_as_c_and_as_cpp_and_its_asserts_hold() {
        let header = workspace_file(HEADER_PATH);
        for (compiler, lang, std) in [("cc", "c", "-std=c11"), ("c++", "c++", "-std=c++17")] {
            let Ok(out) = std::process::Command::new(compiler)
                .args([
                    "-fsyntax-only",
                    "-Wall",
                    "-Wextra",
                    "-Werror",
                    std,
                    "-x",
                    lang,
                ])
                .arg(&header)
                .output()
            else {
                eprintln!("skipped: no `{compiler}` on this machine");
                continue;
            };
            assert!(
                out.status.success(),
                "{compiler} refuses {HEADER_PATH}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
    }

    #[test]
    fn every_catalog_message_and_code_is_declared_with_the_sdks_values() {
        let h = generate();
        for m in pliant_sdk::CATALOG {
            assert!(h.contains(&format!("struct pliant_{} {{", m.short_name)));
            assert!(
                h.contains(&format!("0x{:016x}ull", m.type_id)),
                "{}",
                m.short_name
            );
            assert!(h.contains(&format!("sizeof(pliant_{}) == {}", m.short_name, m.size)));
        }
        assert!(h.contains("#define PLIANT_SAFETY_MODE_STANDBY 1u"));
        assert!(h.contains(&format!("#define PLIANT_ABI_VERSION {}u", abi::ABI_VERSION)));
        assert!(h.contains("#define PLIANT_WRENCH_UNTARED 4u"));
    }
}
