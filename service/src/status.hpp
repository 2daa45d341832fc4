#pragma once
// Errors of the service and their gRPC status codes, mapped in one place (to_status).
#include <exception>
#include <stdexcept>
#include <string>

#include <grpcpp/support/status.h>

namespace rubble::service {

// An error that already knows its gRPC code (NOT_FOUND, ABORTED, ...), thrown by the store and
// the handlers.
class ServiceError : public std::runtime_error {
 public:
  ServiceError(grpc::StatusCode code, const std::string& message)
      : std::runtime_error(message), code_(code) {}
  grpc::StatusCode code() const noexcept { return code_; }

 private:
  grpc::StatusCode code_;
};

// The one mapping from whatever a handler threw to the status the caller sees:
//   ServiceError                       -> its own code
//   rubble::Error invalid_input,
//                 degenerate_geometry  -> INVALID_ARGUMENT
//   rubble::Error cancelled            -> CANCELLED
//   rubble::Error io                   -> INTERNAL ("i/o error: ...")
//   rubble::Error numerical_blowup     -> INTERNAL
//   SqliteError                        -> INTERNAL ("database error: ...")
//   std::bad_alloc                     -> RESOURCE_EXHAUSTED
//   anything else                      -> INTERNAL
grpc::Status to_status(std::exception_ptr error);

// Name of a status code for logs ("INVALID_ARGUMENT").
const char* code_name(grpc::StatusCode code) noexcept;

}  // namespace rubble::service
