// Build mode of the library: compiled (the default) or header-only.
#pragma once

/// Compiled mode (dmpc::dmpc): the declaration headers under include/dmpc/ declare the
/// library's templates `extern template` for double and float, and src/ compiles their
/// definitions (the `-inl.hpp` beside each declaration header) once into the library.
///
/// Header-only mode (define DMPC_HEADER_ONLY, or link dmpc::header_only): each declaration
/// header includes its `-inl.hpp`, so every definition comes from the headers, for any Scalar,
/// and there is nothing to link.
///
/// DMPC_FUNC marks the definitions of the few non-template functions in the `-inl.hpp`
/// files: `inline` in header-only mode, nothing in compiled mode (one definition, in src/).
#ifdef DMPC_HEADER_ONLY
#define DMPC_FUNC inline
#else
#define DMPC_FUNC
#endif
