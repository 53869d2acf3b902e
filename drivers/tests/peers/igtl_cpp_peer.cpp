// A test peer built on the OpenIGTLink reference library (Debian's libopenigtlink-dev), compiled by the
// marus-drivers tests. It decodes every message with the library (CRC checked: Unpack(1)), prints one JSON
// line per message on stdout, and sends the message back re-encoded by the library.
//
//   igtl_cpp_peer echo-server PORT      accept one client, echo until it sends STRING "quit"
//   igtl_cpp_peer echo-client PORT      connect to 127.0.0.1:PORT, same echo loop
//   igtl_cpp_peer bad-crc-server PORT   send a TRANSFORM with a corrupted CRC, then a valid STRING
//   igtl_cpp_peer oversized-server PORT send a header announcing a 2^40-byte body, then (on the next
//                                       connection) a valid STRING
//   igtl_cpp_peer supra-server PORT N   stream N B-mode frames the way SUPRA's OpenIGTLink output does
//
// The library implements header version 1 only (protocol 2); header version 2 is covered with pyigtl.

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include "igtlClientSocket.h"
#include "igtlImageMessage.h"
#include "igtlMessageHeader.h"
#include "igtlOSUtil.h"
#include "igtlPositionMessage.h"
#include "igtlServerSocket.h"
#include "igtlStatusMessage.h"
#include "igtlStringMessage.h"
#include "igtlTimeStamp.h"
#include "igtlTrackingDataMessage.h"
#include "igtlTransformMessage.h"
#include "igtl_header.h"
#include "igtl_util.h"

namespace {

// A bodiless query (GET_/STT_/STP_) of any data type, packed and unpacked by the library.
class QueryMessage : public igtl::MessageBase {
 public:
  typedef QueryMessage Self;
  typedef igtl::MessageBase Superclass;
  typedef igtl::SmartPointer<Self> Pointer;
  igtlTypeMacro(QueryMessage, igtl::MessageBase);
  igtlNewMacro(QueryMessage);
  void SetType(const std::string& type) { this->m_DefaultBodyType = type; }

 protected:
  QueryMessage() {}
  ~QueryMessage() {}
  int GetBodyPackSize() { return 0; }
  int PackBody() { AllocatePack(); return 1; }
  int UnpackBody() { return 1; }
};

// RTS_ of any data type: one status byte.
class RtsMessage : public igtl::MessageBase {
 public:
  typedef RtsMessage Self;
  typedef igtl::MessageBase Superclass;
  typedef igtl::SmartPointer<Self> Pointer;
  igtlTypeMacro(RtsMessage, igtl::MessageBase);
  igtlNewMacro(RtsMessage);
  void SetType(const std::string& type) { this->m_DefaultBodyType = type; }
  void SetStatus(int s) { m_Status = (igtlUint8)s; }
  int GetStatus() const { return m_Status; }

 protected:
  RtsMessage() : m_Status(0) {}
  ~RtsMessage() {}
  int GetBodyPackSize() { return 1; }
  int PackBody() { AllocatePack(); m_Body[0] = m_Status; return 1; }
  int UnpackBody() { m_Status = m_Body[0]; return 1; }
  igtlUint8 m_Status;
};

std::string json_string(const std::string& s) {
  std::string out = "\"";
  for (unsigned char c : s) {
    if (c == '"' || c == '\\') { out += '\\'; out += (char)c; }
    else if (c < 0x20) { char b[8]; snprintf(b, sizeof b, "\\u%04x", c); out += b; }
    else out += (char)c;
  }
  return out + "\"";
}

std::string json_matrix(igtl::Matrix4x4& m) {
  std::string out = "[";
  char b[64];
  for (int r = 0; r < 4; ++r) {
    out += r ? ",[" : "[";
    for (int c = 0; c < 4; ++c) {
      snprintf(b, sizeof b, "%s%.9g", c ? "," : "", m[r][c]);
      out += b;
    }
    out += "]";
  }
  return out + "]";
}

void emit(const std::string& line) {
  printf("%s\n", line.c_str());
  fflush(stdout);
}

std::string header_json(igtl::MessageBase* msg, bool crc_ok) {
  // The library's own conversion of the 32.32 fraction to nanoseconds.
  igtl::TimeStamp::Pointer ts = igtl::TimeStamp::New();
  msg->GetTimeStamp(ts);
  igtlUint32 sec = 0, nsec = 0;
  ts->GetTimeStamp(&sec, &nsec);
  char b[160];
  snprintf(b, sizeof b, "\"sec\":%u,\"nsec\":%u,\"crc_ok\":%s", sec, nsec, crc_ok ? "true" : "false");
  return std::string("{\"event\":\"received\",\"type\":") + json_string(msg->GetDeviceType()) +
         ",\"device\":" + json_string(msg->GetDeviceName()) + "," + b;
}

template <class M>
bool unpack(igtl::Socket* socket, igtl::MessageHeader* header, typename M::Pointer& msg) {
  msg->SetMessageHeader(header);
  msg->AllocatePack();
  if (msg->GetPackBodySize() > 0) socket->Receive(msg->GetPackBodyPointer(), msg->GetPackBodySize());
  int r = msg->Unpack(1);
  // Bodiless messages have nothing to check.
  return msg->GetPackBodySize() == 0 || (r & igtl::MessageHeader::UNPACK_BODY);
}

void copy_header(igtl::MessageBase* from, igtl::MessageBase* to) {
  to->SetDeviceName(from->GetDeviceName());
  igtl::TimeStamp::Pointer ts = igtl::TimeStamp::New();
  from->GetTimeStamp(ts);
  to->SetTimeStamp(ts);
}

bool send(igtl::Socket* socket, igtl::MessageBase* msg) {
  msg->Pack();
  return socket->Send(msg->GetPackPointer(), msg->GetPackSize()) != 0;
}

// Receives, prints and echoes one message. Returns false when the loop should end.
bool echo_one(igtl::Socket* socket) {
  igtl::MessageHeader::Pointer header = igtl::MessageHeader::New();
  header->InitPack();
  int n = socket->Receive(header->GetPackPointer(), header->GetPackSize());
  if (n != header->GetPackSize()) return false;
  int hr = header->Unpack();
  if (!(hr & igtl::MessageHeader::UNPACK_HEADER)) {
    emit("{\"event\":\"unsupported_header\"}");
    return false;
  }
  std::string type = header->GetDeviceType();
  char b[512];

  if (type == "IMAGE") {
    igtl::ImageMessage::Pointer m = igtl::ImageMessage::New();
    bool ok = unpack<igtl::ImageMessage>(socket, header, m);
    int size[3], sub[3], off[3];
    float spacing[3], origin[3];
    m->GetDimensions(size);
    m->GetSubVolume(sub, off);
    m->GetSpacing(spacing);
    m->GetOrigin(origin);
    igtl::Matrix4x4 mat;
    m->GetMatrix(mat);
    unsigned long long crc = crc64((unsigned char*)m->GetScalarPointer(), m->GetSubVolumeImageSize(), 0ULL);
    snprintf(b, sizeof b,
             ",\"size\":[%d,%d,%d],\"spacing\":[%.9g,%.9g,%.9g],\"origin\":[%.9g,%.9g,%.9g],\"scalar_type\":%d,"
             "\"components\":%d,\"endian\":%d,\"coordinate\":%d,\"subvolume_offset\":[%d,%d,%d],"
             "\"subvolume_size\":[%d,%d,%d],\"pixels_crc64\":\"%016llx\",\"matrix\":",
             size[0], size[1], size[2], spacing[0], spacing[1], spacing[2], origin[0], origin[1], origin[2],
             m->GetScalarType(), m->GetNumComponents(), m->GetEndian(), m->GetCoordinateSystem(), off[0], off[1],
             off[2], sub[0], sub[1], sub[2], crc);
    emit(header_json(m, ok) + b + json_matrix(mat) + "}");
    igtl::ImageMessage::Pointer e = igtl::ImageMessage::New();
    e->SetDimensions(size);
    e->SetSpacing(spacing);
    e->SetScalarType(m->GetScalarType());
    e->SetNumComponents(m->GetNumComponents());
    e->SetEndian(m->GetEndian());
    e->SetCoordinateSystem(m->GetCoordinateSystem());
    e->SetSubVolume(sub, off);
    e->SetMatrix(mat);
    e->AllocateScalars();
    memcpy(e->GetScalarPointer(), m->GetScalarPointer(), m->GetSubVolumeImageSize());
    copy_header(m, e);
    return send(socket, e);
  }
  if (type == "TRANSFORM") {
    igtl::TransformMessage::Pointer m = igtl::TransformMessage::New();
    bool ok = unpack<igtl::TransformMessage>(socket, header, m);
    igtl::Matrix4x4 mat;
    m->GetMatrix(mat);
    emit(header_json(m, ok) + ",\"matrix\":" + json_matrix(mat) + "}");
    igtl::TransformMessage::Pointer e = igtl::TransformMessage::New();
    e->SetMatrix(mat);
    copy_header(m, e);
    return send(socket, e);
  }
  if (type == "POSITION") {
    igtl::PositionMessage::Pointer m = igtl::PositionMessage::New();
    bool ok = unpack<igtl::PositionMessage>(socket, header, m);
    float p[3], q[4];
    m->GetPosition(p);
    m->GetQuaternion(q);
    snprintf(b, sizeof b, ",\"position\":[%.9g,%.9g,%.9g],\"quaternion\":[%.9g,%.9g,%.9g,%.9g]}", p[0], p[1], p[2],
             q[0], q[1], q[2], q[3]);
    emit(header_json(m, ok) + b);
    igtl::PositionMessage::Pointer e = igtl::PositionMessage::New();
    e->SetPackType(igtl::PositionMessage::ALL);
    e->SetPosition(p);
    e->SetQuaternion(q);
    copy_header(m, e);
    return send(socket, e);
  }
  if (type == "STATUS") {
    igtl::StatusMessage::Pointer m = igtl::StatusMessage::New();
    bool ok = unpack<igtl::StatusMessage>(socket, header, m);
    snprintf(b, sizeof b, ",\"code\":%d,\"subcode\":%lld,\"error_name\":", m->GetCode(), (long long)m->GetSubCode());
    emit(header_json(m, ok) + b + json_string(m->GetErrorName()) + ",\"message\":" +
         json_string(m->GetStatusString()) + "}");
    igtl::StatusMessage::Pointer e = igtl::StatusMessage::New();
    e->SetCode(m->GetCode());
    e->SetSubCode(m->GetSubCode());
    e->SetErrorName(m->GetErrorName());
    e->SetStatusString(m->GetStatusString());
    copy_header(m, e);
    return send(socket, e);
  }
  if (type == "STRING") {
    igtl::StringMessage::Pointer m = igtl::StringMessage::New();
    bool ok = unpack<igtl::StringMessage>(socket, header, m);
    std::string text = m->GetString();
    snprintf(b, sizeof b, ",\"encoding\":%d,\"text\":", m->GetEncoding());
    emit(header_json(m, ok) + b + json_string(text) + "}");
    if (text == "quit") return false;
    igtl::StringMessage::Pointer e = igtl::StringMessage::New();
    e->SetEncoding(m->GetEncoding());
    e->SetString(text);
    copy_header(m, e);
    return send(socket, e);
  }
  if (type == "TDATA") {
    igtl::TrackingDataMessage::Pointer m = igtl::TrackingDataMessage::New();
    bool ok = unpack<igtl::TrackingDataMessage>(socket, header, m);
    std::string tools = ",\"tools\":[";
    igtl::TrackingDataMessage::Pointer e = igtl::TrackingDataMessage::New();
    for (int i = 0; i < m->GetNumberOfTrackingDataElements(); ++i) {
      igtl::TrackingDataElement::Pointer el;
      m->GetTrackingDataElement(i, el);
      igtl::Matrix4x4 mat;
      el->GetMatrix(mat);
      snprintf(b, sizeof b, "%s{\"name\":%s,\"kind\":%d,\"matrix\":", i ? "," : "", json_string(el->GetName()).c_str(),
               el->GetType());
      tools += b + json_matrix(mat) + "}";
      igtl::TrackingDataElement::Pointer copy = igtl::TrackingDataElement::New();
      copy->SetName(el->GetName());
      copy->SetType(el->GetType());
      copy->SetMatrix(mat);
      e->AddTrackingDataElement(copy);
    }
    emit(header_json(m, ok) + tools + "]}");
    copy_header(m, e);
    return send(socket, e);
  }
  if (type == "STT_TDATA") {
    igtl::StartTrackingDataMessage::Pointer m = igtl::StartTrackingDataMessage::New();
    bool ok = unpack<igtl::StartTrackingDataMessage>(socket, header, m);
    snprintf(b, sizeof b, ",\"resolution_ms\":%d,\"coordinate_name\":", m->GetResolution());
    emit(header_json(m, ok) + b + json_string(m->GetCoordinateName()) + "}");
    igtl::StartTrackingDataMessage::Pointer e = igtl::StartTrackingDataMessage::New();
    e->SetResolution(m->GetResolution());
    e->SetCoordinateName(m->GetCoordinateName());
    copy_header(m, e);
    return send(socket, e);
  }
  if (type == "RTS_TDATA") {
    igtl::RTSTrackingDataMessage::Pointer m = igtl::RTSTrackingDataMessage::New();
    bool ok = unpack<igtl::RTSTrackingDataMessage>(socket, header, m);
    snprintf(b, sizeof b, ",\"status\":%d}", m->GetStatus());
    emit(header_json(m, ok) + b);
    igtl::RTSTrackingDataMessage::Pointer e = igtl::RTSTrackingDataMessage::New();
    e->SetStatus(m->GetStatus());
    copy_header(m, e);
    return send(socket, e);
  }
  if (type.compare(0, 4, "RTS_") == 0) {
    RtsMessage::Pointer m = RtsMessage::New();
    m->SetType(type);
    bool ok = unpack<RtsMessage>(socket, header, m);
    snprintf(b, sizeof b, ",\"status\":%d}", m->GetStatus());
    emit(header_json(m, ok) + b);
    RtsMessage::Pointer e = RtsMessage::New();
    e->SetType(type);
    e->SetStatus(m->GetStatus());
    copy_header(m, e);
    return send(socket, e);
  }
  if (type == "GET_IMAGE" || type == "GET_TRANS" || type == "GET_STATUS" || type == "STP_TDATA") {
    // The library's own query classes.
    igtl::MessageBase::Pointer m;
    igtl::MessageBase::Pointer e;
    if (type == "GET_IMAGE") { m = igtl::GetImageMessage::New(); e = igtl::GetImageMessage::New(); }
    if (type == "GET_TRANS") { m = igtl::GetTransformMessage::New(); e = igtl::GetTransformMessage::New(); }
    if (type == "GET_STATUS") { m = igtl::GetStatusMessage::New(); e = igtl::GetStatusMessage::New(); }
    if (type == "STP_TDATA") { m = igtl::StopTrackingDataMessage::New(); e = igtl::StopTrackingDataMessage::New(); }
    bool ok = unpack<igtl::MessageBase>(socket, header, m);
    emit(header_json(m, ok) + "}");
    copy_header(m, e);
    return send(socket, e);
  }
  if (type.compare(0, 4, "GET_") == 0 || type.compare(0, 4, "STT_") == 0 || type.compare(0, 4, "STP_") == 0) {
    QueryMessage::Pointer m = QueryMessage::New();
    m->SetType(type);
    bool ok = unpack<QueryMessage>(socket, header, m);
    emit(header_json(m, ok) + "}");
    QueryMessage::Pointer e = QueryMessage::New();
    e->SetType(type);
    copy_header(m, e);
    return send(socket, e);
  }
  snprintf(b, sizeof b, "{\"event\":\"skipped\",\"type\":%s}", json_string(type).c_str());
  emit(b);
  socket->Skip(header->GetBodySizeToRead(), 0);
  return true;
}

igtl::ClientSocket::Pointer accept_one(igtl::ServerSocket::Pointer& server) {
  for (;;) {
    igtl::ClientSocket::Pointer s = server->WaitForConnection(200);
    if (s.IsNotNull()) return s;
  }
}

igtl::ServerSocket::Pointer listen_on(int port) {
  igtl::ServerSocket::Pointer server = igtl::ServerSocket::New();
  if (server->CreateServer(port) < 0) {
    fprintf(stderr, "cannot listen on port %d\n", port);
    exit(2);
  }
  char b[64];
  snprintf(b, sizeof b, "{\"event\":\"listening\",\"port\":%d}", port);
  emit(b);
  return server;
}

igtl::StringMessage::Pointer string_message(const char* device, const char* text) {
  igtl::StringMessage::Pointer s = igtl::StringMessage::New();
  s->SetDeviceName(device);
  s->SetString(text);
  s->Pack();
  return s;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 3) {
    fprintf(stderr, "usage: %s MODE PORT [N]\n", argv[0]);
    return 2;
  }
  std::string mode = argv[1];
  int port = atoi(argv[2]);

  if (mode == "echo-client") {
    igtl::ClientSocket::Pointer socket = igtl::ClientSocket::New();
    if (socket->ConnectToServer("127.0.0.1", port) != 0) {
      fprintf(stderr, "cannot connect to port %d\n", port);
      return 2;
    }
    emit("{\"event\":\"connected\"}");
    while (echo_one(socket)) {}
    socket->CloseSocket();
    emit("{\"event\":\"done\"}");
    return 0;
  }

  igtl::ServerSocket::Pointer server = listen_on(port);
  if (mode == "echo-server") {
    igtl::ClientSocket::Pointer socket = accept_one(server);
    while (echo_one(socket)) {}
    socket->CloseSocket();
  } else if (mode == "bad-crc-server") {
    igtl::ClientSocket::Pointer socket = accept_one(server);
    igtl::TransformMessage::Pointer t = igtl::TransformMessage::New();
    t->SetDeviceName("Corrupted");
    igtl::Matrix4x4 m;
    igtl::IdentityMatrix(m);
    m[0][3] = 12.5f;
    t->SetMatrix(m);
    t->Pack();
    // Flip one bit of the body after packing: the header's CRC no longer matches.
    ((unsigned char*)t->GetPackBodyPointer())[5] ^= 0x10;
    socket->Send(t->GetPackPointer(), t->GetPackSize());
    igtl::StringMessage::Pointer s = string_message("AfterBadCrc", "still connected");
    socket->Send(s->GetPackPointer(), s->GetPackSize());
    while (echo_one(socket)) {}
    socket->CloseSocket();
  } else if (mode == "oversized-server") {
    igtl::ClientSocket::Pointer socket = accept_one(server);
    igtl_header h;
    memset(&h, 0, sizeof h);
    h.version = IGTL_HEADER_VERSION;
    strncpy(h.name, "IMAGE", 12);
    strncpy(h.device_name, "Oversized", 20);
    h.body_size = 1ULL << 40;
    igtl_header_convert_byte_order(&h);
    socket->Send(&h, IGTL_HEADER_SIZE);
    unsigned char junk[1024];
    memset(junk, 0xAB, sizeof junk);
    socket->Send(junk, sizeof junk);
    emit("{\"event\":\"sent_oversized\"}");
    // The client must close this connection and come back.
    unsigned char byte;
    socket->Receive(&byte, 1);
    socket->CloseSocket();
    emit("{\"event\":\"first_connection_closed\"}");
    igtl::ClientSocket::Pointer again = accept_one(server);
    emit("{\"event\":\"reconnected\"}");
    igtl::StringMessage::Pointer s = string_message("AfterReconnect", "hello again");
    again->Send(s->GetPackPointer(), s->GetPackSize());
    while (echo_one(again)) {}
    again->CloseSocket();
  } else if (mode == "supra-server") {
    int frames = argc > 3 ? atoi(argv[3]) : 10;
    igtl::ClientSocket::Pointer socket = accept_one(server);
    const int w = 64, h = 48;
    const double resolution = 0.2;  // mm per pixel, isotropic: SUPRA's getImageResolution()
    for (int f = 0; f < frames; ++f) {
      // As SupraLib's OpenIGTLinkOutputDevice::sendImageMessageTemplated<uint8_t>.
      igtl::ImageMessage::Pointer img = igtl::ImageMessage::New();
      img->SetDimensions(w, h, 1);
      img->SetSpacing(resolution, resolution, resolution);
      img->SetScalarTypeToUint8();
      img->SetEndian(igtl::ImageMessage::ENDIAN_LITTLE);
      igtl::Matrix4x4 m;
      igtl::IdentityMatrix(m);
      m[0][0] = -1;
      m[1][1] = -1;
      img->SetMatrix(m);
      img->SetNumComponents(1);
      img->SetDeviceName("IGTL");
      img->AllocateScalars();
      igtl::TimeStamp::Pointer ts = igtl::TimeStamp::New();
      ts->GetTime();
      double now = ts->GetTimeStamp();
      double whole;
      double frac = modf(now, &whole);
      ts->SetTime((igtlUint32)whole, (igtlUint32)(frac * 1e9));
      img->SetTimeStamp(ts);
      unsigned char* p = (unsigned char*)img->GetScalarPointer();
      for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x) p[y * w + x] = (unsigned char)((x + 2 * y + 7 * f) & 0xFF);
      img->Pack();
      if (socket->Send(img->GetPackPointer(), img->GetPackSize()) == 0) break;
      igtlUint32 sec, nsec;
      ts->GetTimeStamp(&sec, &nsec);
      char b[128];
      snprintf(b, sizeof b, "{\"event\":\"sent_frame\",\"frame\":%d,\"sec\":%u,\"nsec\":%u}", f, sec, nsec);
      emit(b);
      igtl::Sleep(30);
    }
    emit("{\"event\":\"done\"}");
    unsigned char byte;
    socket->Receive(&byte, 1);
    socket->CloseSocket();
  } else {
    fprintf(stderr, "unknown mode %s\n", mode.c_str());
    return 2;
  }
  emit("{\"event\":\"done\"}");
  return 0;
}
