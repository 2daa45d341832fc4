#include "connection.hpp"

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>

#include <unistd.h>

#include <fmt/format.h>

#include "rubble/error.hpp"
#include "rubble/sha256.hpp"

namespace rubble::net {
namespace {

std::string read_file(const std::string& path, const char* what) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error(ErrorCode::invalid_input, fmt::format("cannot read the {} file {}", what, path));
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

std::string trim(const std::string& s) {
  const auto first = s.find_first_not_of(" \t\r\n");
  if (first == std::string::npos) return {};
  const auto last = s.find_last_not_of(" \t\r\n");
  return s.substr(first, last - first + 1);
}

// Removes the temporary file unless the download was committed.
class PartialFile {
 public:
  explicit PartialFile(std::string path) : path_(std::move(path)) {}
  PartialFile(const PartialFile&) = delete;
  PartialFile& operator=(const PartialFile&) = delete;
  ~PartialFile() {
    if (!committed_) std::remove(path_.c_str());
  }
  const std::string& path() const { return path_; }
  void commit() { committed_ = true; }

 private:
  std::string path_;
  bool committed_ = false;
};

}  // namespace

Endpoint make_endpoint(const std::string& address, const std::string& token_file, const std::string& tls_ca_file) {
  Endpoint e;
  e.address = address;
  if (!token_file.empty()) {
    e.token = trim(read_file(token_file, "token"));
    if (e.token.empty()) throw Error(ErrorCode::invalid_input, fmt::format("the token file {} is empty", token_file));
  }
  if (!tls_ca_file.empty()) e.tls_ca_pem = read_file(tls_ca_file, "TLS CA");
  return e;
}

std::shared_ptr<grpc::Channel> make_channel(const Endpoint& endpoint) {
  grpc::ChannelArguments args;
  // Artifacts arrive in 1 MiB chunks plus framing; leave headroom over the 4 MiB default anyway.
  args.SetMaxReceiveMessageSize(16 * 1024 * 1024);
  // gRPC's own reconnection backoff grows to two minutes; the callers here retry on their own
  // schedule and want a restarted server to be seen within seconds.
  args.SetInt(GRPC_ARG_INITIAL_RECONNECT_BACKOFF_MS, 500);
  args.SetInt(GRPC_ARG_MAX_RECONNECT_BACKOFF_MS, 5000);
  if (endpoint.tls_ca_pem.empty())
    return grpc::CreateCustomChannel(endpoint.address, grpc::InsecureChannelCredentials(), args);
  grpc::SslCredentialsOptions ssl;
  ssl.pem_root_certs = endpoint.tls_ca_pem;
  return grpc::CreateCustomChannel(endpoint.address, grpc::SslCredentials(ssl), args);
}

std::unique_ptr<grpc::ClientContext> make_context(const Endpoint& endpoint, std::chrono::milliseconds deadline) {
  auto ctx = std::make_unique<grpc::ClientContext>();
  // Per-call metadata rather than call credentials: gRPC drops call credentials on insecure
  // channels, and loopback deployments (and the tests) use those.
  if (!endpoint.token.empty()) ctx->AddMetadata("authorization", "Bearer " + endpoint.token);
  if (deadline.count() > 0) ctx->set_deadline(std::chrono::system_clock::now() + deadline);
  return ctx;
}

std::string status_name(grpc::StatusCode code) {
  switch (code) {
    case grpc::StatusCode::OK: return "ok";
    case grpc::StatusCode::CANCELLED: return "cancelled";
    case grpc::StatusCode::UNKNOWN: return "unknown error";
    case grpc::StatusCode::INVALID_ARGUMENT: return "invalid argument";
    case grpc::StatusCode::DEADLINE_EXCEEDED: return "deadline exceeded";
    case grpc::StatusCode::NOT_FOUND: return "not found";
    case grpc::StatusCode::ALREADY_EXISTS: return "already exists";
    case grpc::StatusCode::PERMISSION_DENIED: return "permission denied";
    case grpc::StatusCode::RESOURCE_EXHAUSTED: return "resource exhausted";
    case grpc::StatusCode::FAILED_PRECONDITION: return "failed precondition";
    case grpc::StatusCode::ABORTED: return "aborted";
    case grpc::StatusCode::OUT_OF_RANGE: return "out of range";
    case grpc::StatusCode::UNIMPLEMENTED: return "unimplemented";
    case grpc::StatusCode::INTERNAL: return "internal error";
    case grpc::StatusCode::UNAVAILABLE: return "unavailable";
    case grpc::StatusCode::DATA_LOSS: return "data loss";
    case grpc::StatusCode::UNAUTHENTICATED: return "unauthenticated";
    default: return fmt::format("status {}", static_cast<int>(code));
  }
}

ExitStatus exit_status_of(grpc::StatusCode code) {
  switch (code) {
    case grpc::StatusCode::OK: return exit_ok;
    case grpc::StatusCode::INVALID_ARGUMENT: return exit_invalid_input;
    case grpc::StatusCode::NOT_FOUND: return exit_not_found;
    case grpc::StatusCode::UNAUTHENTICATED:
    case grpc::StatusCode::PERMISSION_DENIED: return exit_unauthenticated;
    case grpc::StatusCode::UNAVAILABLE:
    case grpc::StatusCode::DEADLINE_EXCEEDED: return exit_unavailable;
    default: return exit_other;
  }
}

bool is_transient(grpc::StatusCode code) {
  return code == grpc::StatusCode::UNAVAILABLE || code == grpc::StatusCode::DEADLINE_EXCEEDED ||
         code == grpc::StatusCode::RESOURCE_EXHAUSTED;
}

grpc::Status download_to_file(grpc::ClientContext& context, grpc::ClientReaderInterface<v1::ArtifactChunk>& reader,
                              const std::string& path, const std::function<bool()>& keep_going) {
  PartialFile part(fmt::format("{}.partial.{}", path, getpid()));
  std::ofstream out(part.path(), std::ios::binary | std::ios::trunc);
  if (!out) {
    context.TryCancel();
    reader.Finish();
    return {grpc::StatusCode::INTERNAL, fmt::format("cannot write {}", part.path())};
  }
  Sha256 hash;
  std::uint64_t received = 0, announced_size = 0;
  std::string announced_sha;
  bool any_chunk = false;
  v1::ArtifactChunk chunk;
  while (reader.Read(&chunk)) {
    if (keep_going && !keep_going()) {
      context.TryCancel();
      reader.Finish();
      return {grpc::StatusCode::CANCELLED, "download stopped"};
    }
    if (chunk.offset() != received) {
      context.TryCancel();
      reader.Finish();
      return {grpc::StatusCode::DATA_LOSS,
              fmt::format("chunk at offset {} where {} bytes had arrived", chunk.offset(), received)};
    }
    out.write(chunk.data().data(), static_cast<std::streamsize>(chunk.data().size()));
    hash.update(chunk.data());
    received += chunk.data().size();
    announced_size = chunk.total_size();
    announced_sha = chunk.sha256();
    any_chunk = true;
  }
  grpc::Status status = reader.Finish();
  if (!status.ok()) return status;
  out.close();
  if (!out) return {grpc::StatusCode::INTERNAL, fmt::format("cannot write {}", part.path())};
  if (!any_chunk) return {grpc::StatusCode::DATA_LOSS, "the server sent no data"};
  if (received != announced_size)
    return {grpc::StatusCode::DATA_LOSS, fmt::format("received {} bytes of {}", received, announced_size)};
  const std::string sha = hash.hex_digest();
  if (sha != announced_sha)
    return {grpc::StatusCode::DATA_LOSS, fmt::format("SHA-256 {} does not match the announced {}", sha, announced_sha)};
  std::error_code ec;
  std::filesystem::rename(part.path(), path, ec);
  if (ec) return {grpc::StatusCode::INTERNAL, fmt::format("cannot rename {} to {}: {}", part.path(), path, ec.message())};
  part.commit();
  return grpc::Status::OK;
}

}  // namespace rubble::net
