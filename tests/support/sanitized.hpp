// True in the AddressSanitizer build (a Debug build, many times slower): tests with large
// numerical cases run smaller ones there.
#pragma once

namespace dmpc_test {
#if defined(__SANITIZE_ADDRESS__)
inline constexpr bool kSanitized = true;
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
inline constexpr bool kSanitized = true;
#else
inline constexpr bool kSanitized = false;
#endif
#else
inline constexpr bool kSanitized = false;
#endif
}  // namespace dmpc_test
