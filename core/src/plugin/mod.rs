//! Plugin host: ABI types, registry of built-ins, dynamic loader.
