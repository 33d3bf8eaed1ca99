// The tables that copy the server's configuration (proto/iamri/v1/server_config.proto) into its
// options structs: one Table<S> per struct S names, for each of its members, the field of the
// same name in the struct's message and the member it sets. The table drives the copy, the check
// that the proto and the struct agree, and the validation of the block. A member without a row
// does not compile (a static_assert on the struct's member count); a field without a row, or of
// another type, is an Internal error at every start. The tables of core/'s options are in
// identifier_config.cc, that of Server::Options in server_config.cc.
//
// Thread-safety: stateless.
#ifndef IAMRI_SERVER_CONFIG_TABLE_H_
#define IAMRI_SERVER_CONFIG_TABLE_H_

#include <google/protobuf/descriptor.h>
#include <google/protobuf/message.h>

#include <cstdint>
#include <iterator>
#include <string>
#include <variant>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/time/time.h"
#include "core/member_count.h"
#include "core/status_macros.h"

namespace iamri::server::config_table {

using google::protobuf::FieldDescriptor;
using google::protobuf::Message;

// Applies the message of a nested options block to its member of S, then validates it;
// `path` names the block in errors ("identifier.frame.pyramid").
template <typename S>
using ApplyNestedFn = absl::Status (*)(const Message& message, const std::string& path,
                                       S* options);

// Sets a part of S from `field` of `message` its own way (a member of a member, a text to
// parse), given or not: it looks at the field's presence itself.
template <typename S>
using SetFieldFn = absl::Status (*)(const Message& message, const FieldDescriptor& field,
                                    S* options);

// A field another part of the code reads (the log settings, which are no server option).
struct ReadElsewhere {};

// One option of the options struct S: the field of its name and the member it sets, a scalar,
// a list, a duration (a string field: "10s"), a nested block or a setter of its own.
template <typename S>
struct Row {
  const char* name;
  std::variant<int S::*, double S::*, bool S::*, uint64_t S::*, std::vector<double> S::*,
               int64_t S::*, std::string S::*, absl::Duration S::*, ApplyNestedFn<S>,
               SetFieldFn<S>, ReadElsewhere>
      member;
};

// The field each alternative of Row::member takes: its C++ type, and whether it is repeated.
// The setters and the fields read elsewhere take any.
constexpr FieldDescriptor::CppType kFieldTypes[] = {
    FieldDescriptor::CPPTYPE_INT32,  FieldDescriptor::CPPTYPE_DOUBLE,
    FieldDescriptor::CPPTYPE_BOOL,   FieldDescriptor::CPPTYPE_UINT64,
    FieldDescriptor::CPPTYPE_DOUBLE, FieldDescriptor::CPPTYPE_INT64,
    FieldDescriptor::CPPTYPE_STRING, FieldDescriptor::CPPTYPE_STRING,
    FieldDescriptor::CPPTYPE_MESSAGE};
constexpr size_t kListAlternative = 4;
constexpr size_t kAnyTypeFrom = std::size(kFieldTypes);

// The rows of S, every member once (kRows), named as in the proto. A table whose struct has a
// member set by several fields, or fields that set no member, says by how many rows it exceeds
// the members (kRowsBeyondMembers; 0 when it does not say).
template <typename S>
struct Table;

template <typename S, typename = void>
struct RowsBeyondMembers {
  static constexpr size_t value = 0;
};
template <typename S>
struct RowsBeyondMembers<S, std::void_t<decltype(Table<S>::kRowsBeyondMembers)>> {
  static constexpr size_t value = Table<S>::kRowsBeyondMembers;
};

template <typename S>
absl::Status ApplyBlock(const Message& message, const std::string& path, S* options);

template <typename M>
struct MemberOf;
template <typename S, typename T>
struct MemberOf<T S::*> {
  using Struct = S;
};

template <auto kMember>
absl::Status ApplyNested(const Message& message, const std::string& path,
                         typename MemberOf<decltype(kMember)>::Struct* options) {
  return ApplyBlock(message, path, &(options->*kMember));
}

// Every field of `descriptor` has exactly one row of S, of its type, and a singular scalar
// field tells whether it was given (proto3 `optional`).
template <typename S>
absl::Status CheckTable(const google::protobuf::Descriptor& descriptor, const std::string& path) {
  if (static_cast<size_t>(descriptor.field_count()) != std::size(Table<S>::kRows)) {
    return absl::InternalError(absl::StrCat(path, ": ", descriptor.full_name(), " has ",
                                            descriptor.field_count(), " fields, its options ",
                                            std::size(Table<S>::kRows)));
  }
  for (const Row<S>& row : Table<S>::kRows) {
    const FieldDescriptor* field = descriptor.FindFieldByName(row.name);
    const size_t kind = row.member.index();
    if (field == nullptr ||
        (kind < kAnyTypeFrom &&
         (field->cpp_type() != kFieldTypes[kind] ||
          field->is_repeated() != (kind == kListAlternative) ||
          (!field->is_repeated() && !field->has_presence())))) {
      return absl::InternalError(absl::StrCat(path, ": option ", row.name, " has no field of its ",
                                              "type in ", descriptor.full_name()));
    }
  }
  return absl::OkStatus();
}

// Sets the member of a row from its field, when the message gives the field.
template <typename S>
struct SetMember {
  const Message& message;
  const FieldDescriptor& field;
  const std::string& path;
  S* options;

  const google::protobuf::Reflection& reflection() const { return *message.GetReflection(); }

  absl::Status operator()(int S::*member) const {
    options->*member = reflection().GetInt32(message, &field);
    return absl::OkStatus();
  }
  absl::Status operator()(double S::*member) const {
    options->*member = reflection().GetDouble(message, &field);
    return absl::OkStatus();
  }
  absl::Status operator()(bool S::*member) const {
    options->*member = reflection().GetBool(message, &field);
    return absl::OkStatus();
  }
  absl::Status operator()(uint64_t S::*member) const {
    options->*member = reflection().GetUInt64(message, &field);
    return absl::OkStatus();
  }
  absl::Status operator()(std::vector<double> S::*member) const {
    std::vector<double>& list = options->*member;
    list.clear();
    for (int i = 0; i < reflection().FieldSize(message, &field); ++i) {
      list.push_back(reflection().GetRepeatedDouble(message, &field, i));
    }
    return absl::OkStatus();
  }
  absl::Status operator()(int64_t S::*member) const {
    options->*member = reflection().GetInt64(message, &field);
    return absl::OkStatus();
  }
  absl::Status operator()(std::string S::*member) const {
    options->*member = reflection().GetString(message, &field);
    return absl::OkStatus();
  }
  absl::Status operator()(absl::Duration S::*member) const {
    const std::string text = reflection().GetString(message, &field);
    if (!absl::ParseDuration(text, &(options->*member))) {
      return absl::InvalidArgumentError(absl::StrFormat(
          "%s: \"%s\" is not a duration (e.g. \"10s\", \"500ms\")", field.name(), text));
    }
    return absl::OkStatus();
  }
  absl::Status operator()(ApplyNestedFn<S> apply) const {
    return apply(reflection().GetMessage(message, &field),
                 path.empty() ? field.name() : absl::StrCat(path, ".", field.name()), options);
  }
  absl::Status operator()(SetFieldFn<S> set) const { return set(message, field, options); }
  absl::Status operator()(ReadElsewhere) const { return absl::OkStatus(); }
};

// Checks the table of S against the message's type, sets the members whose fields `message`
// gives, applies every nested block and runs every setter (given or not: each block is checked
// and validated), then validates S. `path` names the block in errors; empty for the top.
template <typename S>
absl::Status ApplyBlock(const Message& message, const std::string& path, S* options) {
  static_assert(internal::MemberCount<S>() + RowsBeyondMembers<S>::value ==
                    std::size(Table<S>::kRows),
                "every member of an options struct needs its row in its Table");
  const google::protobuf::Descriptor& descriptor = *message.GetDescriptor();
  IAMRI_RETURN_IF_ERROR(CheckTable<S>(descriptor, path));
  const google::protobuf::Reflection& reflection = *message.GetReflection();
  for (const Row<S>& row : Table<S>::kRows) {
    const FieldDescriptor& field = *descriptor.FindFieldByName(row.name);
    const bool given = field.is_repeated() ? reflection.FieldSize(message, &field) > 0
                                           : reflection.HasField(message, &field);
    const bool always = std::holds_alternative<ApplyNestedFn<S>>(row.member) ||
                        std::holds_alternative<SetFieldFn<S>>(row.member);
    if (!given && !always) continue;
    IAMRI_RETURN_IF_ERROR(std::visit(SetMember<S>{message, field, path, options}, row.member));
  }
  const absl::Status valid = options->Validate();
  if (!valid.ok()) {
    return absl::InvalidArgumentError(
        path.empty() ? std::string(valid.message()) : absl::StrCat(path, ": ", valid.message()));
  }
  return absl::OkStatus();
}

}  // namespace iamri::server::config_table

#endif  // IAMRI_SERVER_CONFIG_TABLE_H_
