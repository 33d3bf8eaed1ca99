// Early returns on a non-OK absl::Status or absl::StatusOr, for every layer of the project.
//
//   IAMRI_RETURN_IF_ERROR(store->Put(t));
//   IAMRI_ASSIGN_OR_RETURN(cv::Mat image, DecodeImage(input, limits));
//   IAMRI_ASSIGN_OR_RETURN(result->image, DecodeImage(input, limits));
#ifndef IAMRI_CORE_STATUS_MACROS_H_
#define IAMRI_CORE_STATUS_MACROS_H_

#include <utility>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

// Returns the status of `expr` (an absl::Status) from the enclosing function when it is not OK.
// (Variadic so that an expression holding commas needs no extra parentheses.)
#define IAMRI_RETURN_IF_ERROR(...)                                           \
  do {                                                                       \
    if (::absl::Status iamri_status_ = (__VA_ARGS__); !iamri_status_.ok()) { \
      return iamri_status_;                                                  \
    }                                                                        \
  } while (false)

// Evaluates `rexpr` (an absl::StatusOr<T>); returns its status when not OK, else moves its value
// into `lhs` (a declaration or an lvalue).
#define IAMRI_ASSIGN_OR_RETURN(lhs, ...) \
  IAMRI_ASSIGN_OR_RETURN_IMPL_(IAMRI_STATUS_CONCAT_(iamri_statusor_, __LINE__), lhs, __VA_ARGS__)

#define IAMRI_ASSIGN_OR_RETURN_IMPL_(statusor, lhs, ...)   \
  auto statusor = (__VA_ARGS__);                           \
  if (!statusor.ok()) return std::move(statusor).status(); \
  lhs = *std::move(statusor)

#define IAMRI_STATUS_CONCAT_INNER_(a, b) a##b
#define IAMRI_STATUS_CONCAT_(a, b) IAMRI_STATUS_CONCAT_INNER_(a, b)

#endif  // IAMRI_CORE_STATUS_MACROS_H_
