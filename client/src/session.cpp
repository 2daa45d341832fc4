#include "session.hpp"

#include <fmt/format.h>

namespace rubble::client {

Session::Session(net::Endpoint endpoint)
    : endpoint_(std::move(endpoint)),
      channel_(net::make_channel(endpoint_)),
      campaigns_(v1::CampaignService::NewStub(channel_)),
      runs_(v1::RunService::NewStub(channel_)) {}

void Session::raise(const grpc::Status& status) const {
  if (exit_status_of(status.error_code()) == exit_unavailable)
    throw RpcError(status, fmt::format("cannot reach the server at {}: {}", endpoint_.address, status.error_message()));
  throw RpcError(status, status.error_message());
}

}  // namespace rubble::client
