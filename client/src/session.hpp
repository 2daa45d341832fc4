#pragma once
// The client's connection to the server: the stubs of the two client-facing services, and one
// way to make a call that turns a non-OK status into an RpcError for main() to report.
#include <memory>
#include <stdexcept>
#include <string>
#include <string_view>

#include <grpcpp/grpcpp.h>

#include "rubble/net/connection.hpp"
#include "rubble/v1/rubble.grpc.pb.h"

namespace rubble::client {

// Exit statuses (connection.hpp, shared with the worker).
using net::ExitStatus;
using net::exit_status_of;

class RpcError : public std::runtime_error {
 public:
  explicit RpcError(grpc::Status status, const std::string& message)
      : std::runtime_error(message), status_(std::move(status)) {}
  const grpc::Status& status() const { return status_; }

 private:
  grpc::Status status_;
};

class Session {
 public:
  explicit Session(net::Endpoint endpoint);

  v1::CampaignService::Stub& campaigns() { return *campaigns_; }
  v1::RunService::Stub& runs() { return *runs_; }
  const net::Endpoint& endpoint() const { return endpoint_; }
  std::unique_ptr<grpc::ClientContext> context(std::chrono::milliseconds deadline = std::chrono::seconds(30)) const {
    return net::make_context(endpoint_, deadline);
  }

  // Throws RpcError describing `status` (with the server's address when it cannot be reached).
  [[noreturn]] void raise(const grpc::Status& status) const;
  void check(const grpc::Status& status) const {
    if (!status.ok()) raise(status);
  }

  // A unary call: `session.call(&v1::RunService::Stub::GetRun, session.runs(), request)`.
  template <class Stub, class Request, class Response>
  Response call(grpc::Status (Stub::*method)(grpc::ClientContext*, const Request&, Response*), Stub& stub,
                const Request& request) const {
    Response response;
    auto ctx = context();
    check((stub.*method)(ctx.get(), request, &response));
    return response;
  }

 private:
  net::Endpoint endpoint_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<v1::CampaignService::Stub> campaigns_;
  std::unique_ptr<v1::RunService::Stub> runs_;
};

}  // namespace rubble::client
