#include "rubble/net/connection.hpp"

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <optional>
#include <random>
#include <sstream>

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <fmt/format.h>

#include "rubble/net/printable.hpp"
#include "rubble/error.hpp"
#include "rubble/read_file.hpp"
#include "rubble/sha256.hpp"
#include "rubble/net/token_file.hpp"

namespace rubble::net {
namespace {

namespace fs = std::filesystem;

// A file in the directory of the download's target, created exclusively (never an existing
// file), removed again unless the download was placed.
class PartialFile {
 public:
  explicit PartialFile(const std::string& target) {
    const fs::path t(target);
    const fs::path dir = t.has_parent_path() ? t.parent_path() : fs::path(".");
    std::random_device random;
    for (int tries = 0; fd_ < 0 && tries < 16; ++tries) {
      path_ = (dir / fmt::format(".{}.partial.{}.{:08x}", t.filename().string(), getpid(), random())).string();
      fd_ = ::open(path_.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666);
      if (fd_ < 0 && errno != EEXIST) break;
    }
    if (fd_ < 0)
      throw Error(ErrorCode::io, fmt::format("cannot create a temporary file in {} for {}: {}",
                                             printable(dir.string()), printable(target), std::strerror(errno)));
  }
  PartialFile(const PartialFile&) = delete;
  PartialFile& operator=(const PartialFile&) = delete;
  ~PartialFile() {
    if (fd_ >= 0) ::close(fd_);
    if (!placed_) ::unlink(path_.c_str());
  }
  const std::string& path() const { return path_; }

  // False (errno set) when the bytes could not be written.
  bool write(const std::string& data) {
    for (std::size_t done = 0; done < data.size();) {
      const ssize_t n = ::write(fd_, data.data() + done, data.size() - done);
      if (n < 0 && errno == EINTR) continue;
      if (n < 0) return false;
      done += static_cast<std::size_t>(n);
    }
    return true;
  }
  // Flushes to the disk and closes; false (errno set) when that fails.
  bool finish() {
    const bool synced = ::fsync(fd_) == 0;
    const int saved = errno;
    const bool closed = ::close(fd_) == 0;
    fd_ = -1;
    if (!synced) errno = saved;
    return synced && closed;
  }
  // The file is at its target now (or, linked there, removed under this name): keep it.
  void placed() { placed_ = true; }

 private:
  std::string path_;
  int fd_ = -1;
  bool placed_ = false;
};

// What a file that is not a regular one is, for messages.
std::string file_kind(mode_t mode) {
  if (S_ISDIR(mode)) return "a directory";
  if (S_ISLNK(mode)) return "a symbolic link";
  if (S_ISCHR(mode)) return "a character device";
  if (S_ISBLK(mode)) return "a block device";
  if (S_ISFIFO(mode)) return "a FIFO (named pipe)";
  if (S_ISSOCK(mode)) return "a socket";
  return "not a regular file";
}

void sync_directory_of(const std::string& path) {
  const fs::path p(path);
  const std::string dir = p.has_parent_path() ? p.parent_path().string() : std::string(".");
  const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) return;
  ::fsync(fd);
  ::close(fd);
}

[[noreturn]] void cannot_create(const std::string& target, int error) {
  throw Error(ErrorCode::io, fmt::format("cannot create {}: {}", printable(target), std::strerror(error)));
}

// Puts the verified file at `target`: renamed over what is there (a regular file, checked
// again right before), or linked where nothing is, never replacing what appeared meanwhile.
void place(PartialFile& part, const std::string& target, Placement placement) {
  if (placement == Placement::exclusive) {
    if (::link(part.path().c_str(), target.c_str()) == 0) {
      ::unlink(part.path().c_str());
      part.placed();
    } else {
      const int error = errno;
      if (error == EEXIST) check_download_target(target, false);  // throws: something is there now
      // File systems without hard links: a rename that refuses to replace.
      if (error != EPERM && error != ENOTSUP && error != EOPNOTSUPP) cannot_create(target, error);
      if (::renameat2(AT_FDCWD, part.path().c_str(), AT_FDCWD, target.c_str(), RENAME_NOREPLACE) != 0) {
        const int again = errno;
        if (again == EEXIST) check_download_target(target, false);
        cannot_create(target, again);
      }
      part.placed();
    }
  } else {
    check_download_target(target, true);
    if (::rename(part.path().c_str(), target.c_str()) != 0) cannot_create(target, errno);
    part.placed();
  }
  sync_directory_of(target);
}

grpc::Status abandon(grpc::ClientContext& context, grpc::ClientReaderInterface<v1::ArtifactChunk>& reader,
                     grpc::Status status) {
  context.TryCancel();
  reader.Finish();
  return status;
}

}  // namespace

Endpoint make_endpoint(const std::string& address, const std::string& token_file, const std::string& tls_ca_file) {
  Endpoint e;
  e.address = address;
  // The one token reader (rubble/net/token_file.hpp): a token that would break gRPC's metadata (a line break
  // inside, control bytes, an empty file) is refused here, before any call.
  if (!token_file.empty()) {
    try {
      e.token = read_token_file(token_file);
    } catch (const TokenFileError& error) {
      throw Error(ErrorCode::invalid_input, error.what());
    }
  }
  if (!tls_ca_file.empty()) e.tls_ca_pem = read_file(tls_ca_file, "TLS CA file", ErrorCode::invalid_input);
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

void check_download_target(const std::string& path, bool force) {
  if (path.empty()) throw Error(ErrorCode::invalid_input, "the output path is empty");
  if (path.back() == '/')
    throw Error(ErrorCode::invalid_input,
                fmt::format("{} names a directory; give the path of the file to write", printable(path)));
  struct stat st {};
  if (::lstat(path.c_str(), &st) != 0) {
    if (errno == ENOENT) return;
    throw Error(ErrorCode::io, fmt::format("cannot look at {}: {}", printable(path), std::strerror(errno)));
  }
  if (!S_ISREG(st.st_mode))
    throw Error(ErrorCode::invalid_input,
                fmt::format("{} is {}, not a regular file: it is never replaced, not even with --force",
                            printable(path), file_kind(st.st_mode)));
  if (!force)
    throw Error(ErrorCode::invalid_input, fmt::format("{} exists; give --force to replace it", printable(path)));
}

grpc::Status download_to_file(grpc::ClientContext& context, grpc::ClientReaderInterface<v1::ArtifactChunk>& reader,
                              const std::string& path, const std::function<bool()>& keep_going, Placement placement) {
  std::optional<PartialFile> part;
  try {
    part.emplace(path);
  } catch (...) {
    abandon(context, reader, grpc::Status::OK);
    throw;
  }
  Sha256 hash;
  std::uint64_t received = 0, announced_size = 0;
  std::string announced_sha;
  bool any_chunk = false;
  v1::ArtifactChunk chunk;
  while (reader.Read(&chunk)) {
    if (keep_going && !keep_going()) return abandon(context, reader, {grpc::StatusCode::CANCELLED, "download stopped"});
    if (chunk.offset() != received)
      return abandon(context, reader,
                     {grpc::StatusCode::DATA_LOSS,
                      fmt::format("chunk at offset {} where {} bytes had arrived", chunk.offset(), received)});
    if (!part->write(chunk.data())) {
      const int error = errno;
      abandon(context, reader, grpc::Status::OK);
      throw Error(ErrorCode::io, fmt::format("cannot write {}: {}", printable(part->path()), std::strerror(error)));
    }
    hash.update(chunk.data());
    received += chunk.data().size();
    announced_size = chunk.total_size();
    announced_sha = chunk.sha256();
    any_chunk = true;
  }
  grpc::Status status = reader.Finish();
  if (!status.ok()) return status;
  if (!part->finish())
    throw Error(ErrorCode::io, fmt::format("cannot write {}: {}", printable(part->path()), std::strerror(errno)));
  if (!any_chunk) return {grpc::StatusCode::DATA_LOSS, "the server sent no data"};
  if (received != announced_size)
    return {grpc::StatusCode::DATA_LOSS, fmt::format("received {} bytes of {}", received, announced_size)};
  const std::string sha = hash.hex_digest();
  if (sha != announced_sha)
    return {grpc::StatusCode::DATA_LOSS,
            fmt::format("SHA-256 {} does not match the announced {}", sha, printable(announced_sha))};
  place(*part, path, placement);
  return grpc::Status::OK;
}

}  // namespace rubble::net
