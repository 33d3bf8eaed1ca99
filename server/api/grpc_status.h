// The one conversion of absl::Status (the domain's errors) into grpc::Status.
#ifndef IAMRI_SERVER_GRPC_STATUS_H_
#define IAMRI_SERVER_GRPC_STATUS_H_

#include <grpcpp/support/status.h>

#include "absl/status/status.h"

namespace iamri::server {

// Same code, same message.
grpc::Status ToGrpcStatus(const absl::Status& status);

}  // namespace iamri::server

#endif  // IAMRI_SERVER_GRPC_STATUS_H_
