// The number of members of an aggregate struct, for a table that must name every member of its
// struct: a static_assert beside the table then fails to compile when a member is added without
// its row (server/identifier_config.cc, the timings of core/types.h).
#ifndef IAMRI_CORE_MEMBER_COUNT_H_
#define IAMRI_CORE_MEMBER_COUNT_H_

#include <cstddef>
#include <utility>

namespace iamri::internal {

// Converts to whatever a member is; only named in unevaluated operands.
struct AnyMember {
  template <typename T>
  operator T() const;
};

// Fewer initialisers than members is the point of the probe, not a slip.
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmissing-field-initializers"
template <typename T, typename... A>
constexpr auto AcceptsInitializers(int) -> decltype(T{std::declval<A>()...}, true) {
  return true;
}
#pragma GCC diagnostic pop
template <typename T, typename... A>
constexpr bool AcceptsInitializers(...) {
  return false;
}

// The most initialisers T{...} takes: T's member count, each member initialised whole (a
// member's own constructor taking any argument, as std::optional's, would confuse it).
template <typename T, typename... A>
constexpr size_t MemberCount() {
  if constexpr (AcceptsInitializers<T, A..., AnyMember>(0)) {
    return MemberCount<T, A..., AnyMember>();
  } else {
    return sizeof...(A);
  }
}

}  // namespace iamri::internal

#endif  // IAMRI_CORE_MEMBER_COUNT_H_
