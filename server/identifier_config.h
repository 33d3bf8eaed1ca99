// The `identifier` block of the server's configuration (proto/iamri/v1/server_config.proto)
// into IdentifierOptions, through one table per options struct of core/ (identifier_config.cc;
// the tables are described in config_table.h).
//
// Thread-safety: stateless.
#ifndef IAMRI_SERVER_IDENTIFIER_CONFIG_H_
#define IAMRI_SERVER_IDENTIFIER_CONFIG_H_

#include "absl/status/statusor.h"
#include "core/identifier.h"
#include "iamri/v1/server_config.pb.h"

namespace iamri::server {

// Sets the fields `config` gives over `options` (the preset's values). InvalidArgument for a
// value out of range, naming the innermost block ("identifier.frame.pyramid: ...", each options
// struct's Validate()); Internal when the proto and the tables disagree.
absl::Status ApplyIdentifierConfig(const v1::IdentifierOptions& config,
                                   IdentifierOptions* options);

}  // namespace iamri::server

#endif  // IAMRI_SERVER_IDENTIFIER_CONFIG_H_
