#pragma once
// What the worker and the CLI client share about talking to the server: the channel (plain or
// TLS), the bearer token every call carries, readable names of gRPC status codes, and receiving
// an ArtifactChunk stream into a file that is verified (offsets, size, SHA-256) before it
// appears under its name.
#include <chrono>
#include <functional>
#include <memory>
#include <string>

#include <grpcpp/grpcpp.h>

#include "rubble/exit_status.hpp"
#include "rubble/v1/rubble.grpc.pb.h"

namespace rubble::net {

struct Endpoint {
  std::string address;     // HOST:PORT
  std::string token;       // sent as "authorization: Bearer <token>"; empty: no metadata
  std::string tls_ca_pem;  // root certificates; empty: a plain (insecure) channel
};

// Reads the token file (rubble::read_token_file: one token of printable ASCII, white space
// around it dropped) and the CA file; either path may be empty. Throws rubble::Error(invalid_input)
// naming the file and the rule it breaks when it cannot be read or holds no usable token.
Endpoint make_endpoint(const std::string& address, const std::string& token_file, const std::string& tls_ca_file);

std::shared_ptr<grpc::Channel> make_channel(const Endpoint& endpoint);

// A context carrying the token, with a deadline (zero: none, for long streams).
std::unique_ptr<grpc::ClientContext> make_context(const Endpoint& endpoint,
                                                  std::chrono::milliseconds deadline = std::chrono::seconds(30));

// "invalid argument", "unavailable", ...: how the status is named in messages.
std::string status_name(grpc::StatusCode code);

// Exit statuses: one set for every program (rubble/exit_status.hpp).
using rubble::ExitStatus;
// The exit status a call that ended with `code` leads to.
ExitStatus exit_status_of(grpc::StatusCode code);

// True for the codes worth retrying after a pause: the server is down, restarting or overloaded.
bool is_transient(grpc::StatusCode code);

// Where a verified download goes: `replace` renames it over the target (a regular file or
// nothing; check_download_target(path, true) is asked again right before), `exclusive` links it
// there and fails if anything appeared at the target meanwhile (`rubble fetch` without --force).
enum class Placement { replace, exclusive };

// Throws rubble::Error(invalid_input) when `path` may not be written: it is anything but a
// regular file (a directory, a symbolic link even a dangling one, a device, a FIFO, a socket:
// never replaced), or a regular file and `force` is false ("PATH exists; give --force to replace
// it"); rubble::Error(io) when it cannot be looked at. Nothing at `path`: returns.
void check_download_target(const std::string& path, bool force);

// Reads every chunk of `reader` into `path`: first into a new temporary file in the same
// directory, then, once the stream ended OK, the offsets were contiguous and the size and
// SHA-256 match what the chunks announce, flushed and placed as `placement` says. Returns the
// stream's status, DATA_LOSS for a file that does not verify, CANCELLED when `keep_going`
// returned false (it is asked before each chunk). A local file problem is not a status: it
// throws rubble::Error, io when the file cannot be created or written, invalid_input when the
// target may not be replaced (check_download_target). Nothing is left behind on failure.
grpc::Status download_to_file(grpc::ClientContext& context, grpc::ClientReaderInterface<v1::ArtifactChunk>& reader,
                              const std::string& path, const std::function<bool()>& keep_going = {},
                              Placement placement = Placement::replace);

}  // namespace rubble::net
