// The frame codec: exact layout, round trip, and every corrupted field rejected with its reason.
// Also the in-process node behaviour that needs no other process: two nodes in one process over
// loopback TCP (handshake, a round, a miss, a dead peer, ZmqExchange with float).
#include <dmpc/transport/zmq_exchange.hpp>

#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <limits>
#include <thread>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

namespace {

using dmpc::wire::Decoded;
using dmpc::wire::Header;
using dmpc::wire::Kind;
using dmpc::wire::Reject;
using Bytes = std::vector<std::uint8_t>;

const dmpc::wire::Limits kLimits{3, 64};

Bytes frame_of(Kind kind, std::uint16_t sender, std::int64_t sample, std::vector<double> payload,
               std::uint32_t incarnation = 0xA1B2C3D4u) {
  Header h;
  h.kind = kind;
  h.sender = sender;
  h.incarnation = incarnation;
  h.sample = sample;
  Bytes out;
  dmpc::wire::encode(h, payload.data(), payload.size(), out);
  return out;
}

Reject reason(const Bytes& b, dmpc::wire::Limits limits = kLimits) {
  return dmpc::wire::decode(b.data(), b.size(), limits).reject;
}

TEST(Crc32, KnownCheckValue) {
  const char* text = "123456789";
  EXPECT_EQ(dmpc::wire::crc32(reinterpret_cast<const std::uint8_t*>(text), 9), 0xCBF43926u);
  EXPECT_EQ(dmpc::wire::crc32(nullptr, 0), 0u);
}

TEST(Wire, LayoutIsLittleEndianAndDocumented) {
  const Bytes b = frame_of(Kind::Plan, 0x0102, 0x0A0B0C0D0E0F1011LL, {1.0}, 0x11223344u);
  ASSERT_EQ(b.size(), dmpc::wire::frame_bytes(1));
  EXPECT_EQ(b.size(), 36u);
  EXPECT_EQ(std::memcmp(b.data(), "DMPC", 4), 0);
  EXPECT_EQ(b[4], 1);  // version
  EXPECT_EQ(b[5], 2);  // kind plan
  EXPECT_EQ(b[6], 0x02);
  EXPECT_EQ(b[7], 0x01);
  EXPECT_EQ(b[8], 0x44);
  EXPECT_EQ(b[11], 0x11);
  EXPECT_EQ(b[12], 1);  // count
  EXPECT_EQ(b[13] | b[14] | b[15], 0);
  EXPECT_EQ(b[16], 0x11);
  EXPECT_EQ(b[23], 0x0A);
  // 1.0 = 0x3FF0000000000000, little-endian
  EXPECT_EQ(b[24 + 7], 0x3F);
  EXPECT_EQ(b[24 + 6], 0xF0);
  const std::uint32_t crc = dmpc::wire::crc32(b.data(), 32);
  EXPECT_EQ(b[32], crc & 0xFF);
  EXPECT_EQ(b[35], crc >> 24);
}

TEST(Wire, RoundTripKeepsEveryBit) {
  const std::vector<double> payload{0.0,
                                    -0.0,
                                    1e-310,
                                    -1.5e300,
                                    0.1,
                                    std::nextafter(1.0, 2.0),
                                    std::numeric_limits<double>::max(),
                                    std::numeric_limits<double>::denorm_min()};
  const Bytes b = frame_of(Kind::Measurement, 2, 123456789012LL, payload, 7);
  const Decoded d = dmpc::wire::decode(b.data(), b.size(), kLimits);
  ASSERT_TRUE(d.ok()) << dmpc::wire::to_string(d.reject);
  EXPECT_EQ(d.header.kind, Kind::Measurement);
  EXPECT_EQ(d.header.sender, 2);
  EXPECT_EQ(d.header.incarnation, 7u);
  EXPECT_EQ(d.header.sample, 123456789012LL);
  ASSERT_EQ(d.header.count, payload.size());
  for (std::size_t i = 0; i < payload.size(); ++i) {
    const double v = d.number(i);
    EXPECT_EQ(std::memcmp(&v, &payload[i], 8), 0) << i;  // bit-exact, sign of zero included
  }
  // Empty payload (bye) round trips too.
  const Bytes bye = frame_of(Kind::Bye, 1, 0, {});
  EXPECT_EQ(bye.size(), 28u);
  EXPECT_TRUE(dmpc::wire::decode(bye.data(), bye.size(), kLimits).ok());
}

// Corrupt one field of a valid frame, re-seal the CRC (so the field check, not the checksum,
// must catch it), and expect that field's reason.
struct Corruption {
  const char* name;
  void (*apply)(Bytes&);
  Reject expected;
};

void put_u32(Bytes& b, std::size_t at, std::uint32_t v) {
  for (int i = 0; i < 4; ++i) b[at + i] = static_cast<std::uint8_t>(v >> (8 * i));
}

TEST(Wire, EveryCorruptedFieldIsRejectedWithItsReason) {
  const Corruption cases[] = {
      {"magic", [](Bytes& b) { b[1] = 'X'; }, Reject::BadMagic},
      {"version", [](Bytes& b) { b[4] = 2; }, Reject::BadVersion},
      {"kind 0", [](Bytes& b) { b[5] = 0; }, Reject::UnknownKind},
      {"kind 9", [](Bytes& b) { b[5] = 9; }, Reject::UnknownKind},
      {"sender out of range", [](Bytes& b) { b[6] = 3; }, Reject::BadSender},
      {"sender high byte", [](Bytes& b) { b[7] = 1; }, Reject::BadSender},
      {"incarnation 0", [](Bytes& b) { put_u32(b, 8, 0); }, Reject::BadIncarnation},
      {"count above limit", [](Bytes& b) { put_u32(b, 12, 65); }, Reject::TooLong},
      {"count huge", [](Bytes& b) { put_u32(b, 12, 0xFFFFFFFFu); }, Reject::TooLong},
      {"count larger than payload", [](Bytes& b) { put_u32(b, 12, 3); }, Reject::Truncated},
      {"count smaller than payload", [](Bytes& b) { put_u32(b, 12, 1); }, Reject::LengthMismatch},
      {"negative sample", [](Bytes& b) { b[23] = 0x80; }, Reject::BadSample},
      {"NaN",
       [](Bytes& b) {
         b[24 + 7] = 0x7F;
         b[24 + 6] = 0xF8;
       },
       Reject::NonFinite},
      {"+Inf",
       [](Bytes& b) {
         std::memset(&b[32], 0, 8);
         b[39] = 0x7F;
         b[38] = 0xF0;
       },
       Reject::NonFinite},
      {"-Inf",
       [](Bytes& b) {
         std::memset(&b[32], 0, 8);
         b[39] = 0xFF;
         b[38] = 0xF0;
       },
       Reject::NonFinite},
  };
  for (const auto& c : cases) {
    Bytes b = frame_of(Kind::Plan, 1, 5, {0.25, -3.0});
    ASSERT_EQ(reason(b), Reject::Ok);
    c.apply(b);
    dmpc::wire::seal(b);
    EXPECT_EQ(reason(b), c.expected) << c.name << ": got " << dmpc::wire::to_string(reason(b));
  }
}

TEST(Wire, AnySingleBitFlipIsCaught) {
  const Bytes good = frame_of(Kind::Plan, 1, 5, {0.25, -3.0});
  for (std::size_t byte = 0; byte < good.size(); ++byte)
    for (int bit = 0; bit < 8; ++bit) {
      Bytes b = good;
      b[byte] ^= static_cast<std::uint8_t>(1u << bit);
      EXPECT_NE(reason(b), Reject::Ok) << "byte " << byte << " bit " << bit;
    }
}

TEST(Wire, TruncationAtEveryLengthAndTrailingBytes) {
  const Bytes good = frame_of(Kind::Plan, 1, 5, {0.25, -3.0});
  for (std::size_t n = 0; n < good.size(); ++n) {
    const Bytes b(good.begin(), good.begin() + static_cast<std::ptrdiff_t>(n));
    const Reject r = reason(b);
    EXPECT_TRUE(r == Reject::Truncated) << n << ": " << dmpc::wire::to_string(r);
  }
  Bytes longer = good;
  longer.push_back(0);
  EXPECT_EQ(reason(longer), Reject::LengthMismatch);
  EXPECT_EQ(dmpc::wire::decode(nullptr, 100, kLimits).reject, Reject::Truncated);
}

TEST(Wire, ChecksumMismatchIsNamed) {
  Bytes b = frame_of(Kind::Plan, 1, 5, {0.25, -3.0});
  b.back() ^= 0x01;
  EXPECT_EQ(reason(b), Reject::BadChecksum);
  Bytes c = frame_of(Kind::Plan, 1, 5, {0.25, -3.0});
  c[30] ^= 0x10;  // payload bit: only the CRC can tell
  EXPECT_EQ(reason(c), Reject::BadChecksum);
}

TEST(Wire, EveryReasonHasAName) {
  for (int r = 0; r < dmpc::wire::kRejectReasons; ++r)
    EXPECT_STRNE(dmpc::wire::to_string(static_cast<Reject>(r)), "unknown") << r;
}

// ------------------------------------------------------------------------ two nodes, one process

std::vector<dmpc::NodeSettings> pair_settings() {
  const auto ports = dmpc::free_loopback_ports(2);
  EXPECT_EQ(ports.size(), 2u);
  std::vector<dmpc::NodeSettings> s(2);
  for (int i = 0; i < 2; ++i) {
    s[i].id = i;
    for (int p : ports) s[i].endpoints.push_back("tcp://127.0.0.1:" + std::to_string(p));
    s[i].dead_after = 3;
    s[i].log = false;
    s[i].linger_ms = 0;
  }
  return s;
}

TEST(Node, HandshakeRoundMissAndDeadPeer) {
  auto s = pair_settings();
  auto a = std::make_shared<dmpc::ZmqNode>(s[0]);
  auto b = std::make_shared<dmpc::ZmqNode>(s[1]);
  a->expect(Kind::Plan, 1, 2);
  b->expect(Kind::Plan, 0, 2);
  bool b_ok = false;
  std::thread tb([&] { b_ok = b->handshake({0}, std::chrono::seconds(10)); });
  const bool a_ok = a->handshake({1}, std::chrono::seconds(10));
  tb.join();
  ASSERT_TRUE(a_ok);
  ASSERT_TRUE(b_ok);
  EXPECT_TRUE(a->through(1));

  // Round 0: b's frame arrives (the first frame after the handshake is not lost).
  const double p0[2] = {1.0, 2.0};
  ASSERT_TRUE(b->send(Kind::Plan, 0, p0, 2));
  const auto soon = [] { return dmpc::ZmqNode::Clock::now() + std::chrono::seconds(5); };
  EXPECT_EQ(a->gather(Kind::Plan, 0, {1}, soon()), 1);
  EXPECT_EQ(a->latest(Kind::Plan, 1).sample, 0);
  EXPECT_EQ(a->latest(Kind::Plan, 1).payload, (std::vector<double>{1.0, 2.0}));

  // An early frame (sample 2) is kept, a round without the frame is a miss.
  const double p2[2] = {5.0, 6.0};
  b->send(Kind::Plan, 2, p2, 2);
  a->pump(std::chrono::milliseconds(50));
  const auto short_deadline = [] {
    return dmpc::ZmqNode::Clock::now() + std::chrono::milliseconds(50);
  };
  EXPECT_EQ(a->gather(Kind::Plan, 1, {1}, short_deadline()), 0);
  EXPECT_EQ(a->stats().peers[1].misses, 1);
  EXPECT_EQ(a->stats().peers[1].early, 1);
  EXPECT_EQ(a->latest(Kind::Plan, 1).sample, 0);  // the older plan is kept for shifting
  EXPECT_EQ(a->gather(Kind::Plan, 2, {1}, soon()), 1);
  EXPECT_EQ(a->latest(Kind::Plan, 1).payload[0], 5.0);

  // A late frame (sample 1 after round 2) is stale.
  b->send(Kind::Plan, 1, p0, 2);
  a->pump(std::chrono::milliseconds(50));
  EXPECT_EQ(a->gather(Kind::Plan, 3, {1}, short_deadline()), 0);
  EXPECT_EQ(a->stats().peers[1].stale, 1);

  // dead_after = 3 consecutive misses: dead, then not waited for (the round returns at once).
  a->gather(Kind::Plan, 4, {1}, short_deadline());
  a->gather(Kind::Plan, 5, {1}, short_deadline());
  EXPECT_TRUE(a->stats().peers[1].dead);
  EXPECT_EQ(a->stats().peers[1].dead_at, 5);
  const auto t0 = dmpc::ZmqNode::Clock::now();
  a->gather(Kind::Plan, 6, {1}, dmpc::ZmqNode::Clock::now() + std::chrono::seconds(2));
  EXPECT_LT(dmpc::ZmqNode::Clock::now() - t0, std::chrono::milliseconds(1000));

  // Any frame of its incarnation revives it.
  b->send(Kind::Plan, 7, p0, 2);
  a->pump(std::chrono::milliseconds(50));  // a dead peer is not waited for: let it arrive
  EXPECT_EQ(a->gather(Kind::Plan, 7, {1}, soon()), 1);
  EXPECT_FALSE(a->stats().peers[1].dead);
  EXPECT_EQ(a->stats().peers[1].revivals, 1);

  // Bye: no longer waited for, no misses counted.
  b->send_bye();
  a->pump(std::chrono::milliseconds(100));
  EXPECT_TRUE(a->stats().peers[1].left);
  const auto misses = a->stats().peers[1].misses;
  a->gather(Kind::Plan, 8, {1}, soon());
  EXPECT_EQ(a->stats().peers[1].misses, misses);
}

TEST(Node, ExchangeDeliversPlansAsTheCoreExpects) {
  auto s = pair_settings();
  auto a = std::make_shared<dmpc::ZmqNode>(s[0]);
  auto b = std::make_shared<dmpc::ZmqNode>(s[1]);
  dmpc::ZmqExchange<float> ea(a, {1, 3}, std::chrono::milliseconds(2000), {1});
  dmpc::ZmqExchange<double> eb(b, {1, 3}, std::chrono::milliseconds(2000), {0});
  EXPECT_EQ(ea.senders(), (std::vector<int>{1}));
  std::thread tb([&] { b->handshake({0}, std::chrono::seconds(10)); });
  ASSERT_TRUE(a->handshake({1}, std::chrono::seconds(10)));
  tb.join();

  dmpc::Message<double> m;
  m.sender = 1;
  m.sample = 0;
  m.payload = dmpc::Vector<double>::Constant(3, 0.5);
  eb.publish(m);
  // The core's inbox: one slot per neighbour, sender preset (LocalController::make_inbox).
  dmpc::Inbox<float> inbox(1);
  inbox[0].sender = 1;
  inbox[0].payload.setZero(3);
  ea.collect(0, 1, inbox);  // round 1 wants sample 0
  EXPECT_EQ(inbox[0].sender, 1);
  EXPECT_EQ(inbox[0].sample, 0);
  EXPECT_FLOAT_EQ(inbox[0].payload(2), 0.5f);

  // A double beyond float range is not delivered to a float controller (nor cast: UB).
  m.sample = 1;
  m.payload(0) = 1e300;
  eb.publish(m);
  ea.collect(0, 2, inbox);
  EXPECT_EQ(inbox[0].sample, 0);

  // A joiner's offset: local sample 0 of a node that joined at global sample 10.
  ea.set_sample_offset(10);
  inbox[0].sample = -1;  // a joiner starts with a fresh inbox
  m.sample = 10;
  m.payload.setConstant(0.25);
  eb.publish(m);
  ea.collect(0, 1, inbox);  // local 1 = global 11 wants global 10 = local 0
  EXPECT_EQ(inbox[0].sample, 0);
  EXPECT_FLOAT_EQ(inbox[0].payload(0), 0.25f);

  EXPECT_THROW(ea.collect(1, 0, inbox), dmpc::InvalidArgument);
  // A slot whose sender the exchange does not listen to (here: unset, or itself).
  for (dmpc::Index bad : {dmpc::Index(-1), dmpc::Index(0), dmpc::Index(7)}) {
    dmpc::Inbox<float> wrong(1);
    wrong[0].sender = bad;
    EXPECT_THROW(ea.collect(0, 3, wrong), dmpc::InvalidArgument) << bad;
  }
  EXPECT_THROW(dmpc::ZmqExchange<double>(a, {1, 3}, std::chrono::milliseconds(1), {0}),
               dmpc::InvalidArgument);  // itself
  EXPECT_THROW(dmpc::ZmqExchange<double>(a, {1, 3}, std::chrono::milliseconds(1), {1, 1}),
               dmpc::InvalidArgument);  // twice
  m.sender = 0;
  EXPECT_THROW(eb.publish(m), dmpc::InvalidArgument);
}

TEST(Node, SettingsAreValidated) {
  dmpc::NodeSettings s;
  EXPECT_THROW(dmpc::ZmqNode{s}, dmpc::InvalidArgument);  // no endpoints
  s.endpoints = {"tcp://127.0.0.1:1", "tcp://127.0.0.1:2"};
  s.id = 2;
  EXPECT_THROW(dmpc::ZmqNode{s}, dmpc::InvalidArgument);
  s.id = 0;
  s.faults.drop_probability = 1.5;
  EXPECT_THROW(dmpc::ZmqNode{s}, dmpc::InvalidArgument);
  s.faults.drop_probability = 0;
  for (const std::vector<int>& links :
       {std::vector<int>{0}, std::vector<int>{2}, std::vector<int>{-1}, std::vector<int>{1, 1}}) {
    s.links = links;
    EXPECT_THROW(dmpc::ZmqNode{s}, dmpc::InvalidArgument);  // itself, out of range, twice
  }
  s.links.clear();
  s.endpoints[0] = "tcp://256.0.0.1:1";
  EXPECT_THROW(dmpc::ZmqNode{s}, dmpc::TransportError);
}

}  // namespace
