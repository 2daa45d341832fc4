#include "status.hpp"

#include <new>

#include "db.hpp"
#include "rubble/error.hpp"

namespace rubble::service {

grpc::Status to_status(std::exception_ptr error) {
  try {
    std::rethrow_exception(error);
  } catch (const ServiceError& e) {
    return {e.code(), e.what()};
  } catch (const rubble::Error& e) {
    switch (e.code()) {
      case ErrorCode::invalid_input:
      case ErrorCode::degenerate_geometry:
        return {grpc::StatusCode::INVALID_ARGUMENT, e.what()};
      case ErrorCode::cancelled:
        return {grpc::StatusCode::CANCELLED, e.what()};
      case ErrorCode::io:
        return {grpc::StatusCode::INTERNAL, std::string("i/o error: ") + e.what()};
      case ErrorCode::numerical_blowup:
        return {grpc::StatusCode::INTERNAL, e.what()};
    }
    return {grpc::StatusCode::INTERNAL, e.what()};
  } catch (const SqliteError& e) {
    return {grpc::StatusCode::INTERNAL, std::string("database error: ") + e.what()};
  } catch (const std::bad_alloc&) {
    return {grpc::StatusCode::RESOURCE_EXHAUSTED, "out of memory while handling the call"};
  } catch (const std::exception& e) {
    return {grpc::StatusCode::INTERNAL, std::string("internal error: ") + e.what()};
  } catch (...) {
    return {grpc::StatusCode::INTERNAL, "internal error (unknown exception)"};
  }
}

const char* code_name(grpc::StatusCode code) noexcept {
  switch (code) {
    case grpc::StatusCode::OK: return "OK";
    case grpc::StatusCode::CANCELLED: return "CANCELLED";
    case grpc::StatusCode::UNKNOWN: return "UNKNOWN";
    case grpc::StatusCode::INVALID_ARGUMENT: return "INVALID_ARGUMENT";
    case grpc::StatusCode::DEADLINE_EXCEEDED: return "DEADLINE_EXCEEDED";
    case grpc::StatusCode::NOT_FOUND: return "NOT_FOUND";
    case grpc::StatusCode::ALREADY_EXISTS: return "ALREADY_EXISTS";
    case grpc::StatusCode::PERMISSION_DENIED: return "PERMISSION_DENIED";
    case grpc::StatusCode::UNAUTHENTICATED: return "UNAUTHENTICATED";
    case grpc::StatusCode::RESOURCE_EXHAUSTED: return "RESOURCE_EXHAUSTED";
    case grpc::StatusCode::FAILED_PRECONDITION: return "FAILED_PRECONDITION";
    case grpc::StatusCode::ABORTED: return "ABORTED";
    case grpc::StatusCode::OUT_OF_RANGE: return "OUT_OF_RANGE";
    case grpc::StatusCode::UNIMPLEMENTED: return "UNIMPLEMENTED";
    case grpc::StatusCode::INTERNAL: return "INTERNAL";
    case grpc::StatusCode::UNAVAILABLE: return "UNAVAILABLE";
    case grpc::StatusCode::DATA_LOSS: return "DATA_LOSS";
    default: return "?";
  }
}

}  // namespace rubble::service
