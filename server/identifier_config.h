// The `identifier` block of the server's configuration (proto/iamri/v1/server_config.proto)
// into IdentifierOptions. One table per options struct of core/ (identifier_config.cc) names,
// for each of its members, the ServerConfig field of that name; the table drives the copy, the
// check that the proto and the structs agree, and the validation of every block. A member
// without a row does not compile; a field without a row, or of another type, is an Internal
// error at every start.
//
// Thread-safety: stateless.
#ifndef IAMRI_SERVER_IDENTIFIER_CONFIG_H_
#define IAMRI_SERVER_IDENTIFIER_CONFIG_H_

#include "absl/status/statusor.h"
#include "core/identifier.h"
#include "iamri/v1/server_config.pb.h"

namespace iamri::server {

// The preset (`preset`, "default" when not given), then the fields `config.identifier()` sets.
// InvalidArgument for an unknown preset or a value out of range, naming the innermost block
// ("identifier.frame.pyramid: ...", each options struct's Validate()); Internal when the proto
// and the tables disagree.
absl::StatusOr<IdentifierOptions> ToIdentifierOptions(const v1::ServerConfig& config);

}  // namespace iamri::server

#endif  // IAMRI_SERVER_IDENTIFIER_CONFIG_H_
