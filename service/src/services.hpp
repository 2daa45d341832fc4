#pragma once
// The three gRPC services of rubble.v1 over the Store. Every handler checks the caller's token
// first and turns whatever it throws into a status through to_status (status.hpp), so nothing a
// caller sends can take the server down.
#include <atomic>

#include "auth.hpp"
#include "stream_slots.hpp"
#include "rubble/v1/rubble.grpc.pb.h"
#include "store.hpp"
#include "submission.hpp"

namespace rubble::service {

struct ServiceContext {
  Store& store;
  const Auth& auth;
  const std::atomic<bool>& shutting_down;
  StreamSlots& streams;  // WatchCampaign, DownloadArtifact, DownloadPacking, Complete
  // Client queries that read much (SubmitCampaign, GetCampaign, ListCampaigns, GetRun, ListRuns,
  // GetAnalysis, RetryRuns, CancelCampaign): each holds a server thread while it waits for the
  // store, so they are bounded too.
  StreamSlots& queries;
  Limits limits;
  std::uint64_t max_upload_bytes = 2ull << 30;     // 2 GiB
  std::size_t max_chunk_bytes = 1u << 20;          // 1 MiB
  int max_page_size = 1000;
};

class CampaignServiceImpl final : public v1::CampaignService::Service {
 public:
  explicit CampaignServiceImpl(ServiceContext& c) : c_(c) {}
  grpc::Status SubmitCampaign(grpc::ServerContext*, const v1::SubmitCampaignRequest*, v1::SubmitCampaignResponse*) override;
  grpc::Status GetCampaign(grpc::ServerContext*, const v1::GetCampaignRequest*, v1::Campaign*) override;
  grpc::Status ListCampaigns(grpc::ServerContext*, const v1::ListCampaignsRequest*, v1::ListCampaignsResponse*) override;
  grpc::Status CancelCampaign(grpc::ServerContext*, const v1::CancelCampaignRequest*, v1::Campaign*) override;
  grpc::Status WatchCampaign(grpc::ServerContext*, const v1::WatchCampaignRequest*,
                             grpc::ServerWriter<v1::CampaignProgress>*) override;
  grpc::Status GetAnalysis(grpc::ServerContext*, const v1::GetAnalysisRequest*, v1::CampaignAnalysis*) override;

 private:
  ServiceContext& c_;
};

class RunServiceImpl final : public v1::RunService::Service {
 public:
  explicit RunServiceImpl(ServiceContext& c) : c_(c) {}
  grpc::Status GetRun(grpc::ServerContext*, const v1::GetRunRequest*, v1::Run*) override;
  grpc::Status ListRuns(grpc::ServerContext*, const v1::ListRunsRequest*, v1::ListRunsResponse*) override;
  grpc::Status CancelRun(grpc::ServerContext*, const v1::CancelRunRequest*, v1::Run*) override;
  grpc::Status DownloadArtifact(grpc::ServerContext*, const v1::DownloadArtifactRequest*,
                                grpc::ServerWriter<v1::ArtifactChunk>*) override;
  grpc::Status RetryRuns(grpc::ServerContext*, const v1::RetryRunsRequest*, v1::RetryRunsResponse*) override;

 private:
  ServiceContext& c_;
};

class WorkerServiceImpl final : public v1::WorkerService::Service {
 public:
  explicit WorkerServiceImpl(ServiceContext& c) : c_(c) {}
  grpc::Status Lease(grpc::ServerContext*, const v1::LeaseRequest*, v1::LeaseResponse*) override;
  grpc::Status Heartbeat(grpc::ServerContext*, const v1::HeartbeatRequest*, v1::HeartbeatResponse*) override;
  grpc::Status DownloadPacking(grpc::ServerContext*, const v1::DownloadPackingRequest*,
                               grpc::ServerWriter<v1::ArtifactChunk>*) override;
  grpc::Status Complete(grpc::ServerContext*, grpc::ServerReader<v1::CompleteRequest>*, v1::CompleteResponse*) override;
  grpc::Status Fail(grpc::ServerContext*, const v1::FailRequest*, v1::FailResponse*) override;
  grpc::Status Release(grpc::ServerContext*, const v1::ReleaseRequest*, v1::ReleaseResponse*) override;
  grpc::Status UploadCheckpoint(grpc::ServerContext*, grpc::ServerReader<v1::UploadCheckpointRequest>*,
                                v1::UploadCheckpointResponse*) override;
  grpc::Status DownloadCheckpoint(grpc::ServerContext*, const v1::DownloadCheckpointRequest*,
                                  grpc::ServerWriter<v1::ArtifactChunk>*) override;

 private:
  ServiceContext& c_;
};

}  // namespace rubble::service
